"""The notebook quickstart (examples/quickstart.ipynb), executed as a user would run it, so it cannot rot."""

import nbformat
from conftest import ROOT
from nbclient import NotebookClient


def test_the_quickstart_notebook_runs_and_shows_its_results(tmp_path):
    notebook = nbformat.read(ROOT / "examples" / "quickstart.ipynb", as_version=4)
    client = NotebookClient(notebook, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "area of E_spec(0) over X0:" in text and "area of E_spec(d_b):" in text and "largest witness" in text
    rich = [o for o in outputs if o.output_type == "execute_result"]
    assert any("text/html" in o.data and "spec = " in o.data["text/html"] for o in rich)  # the Estimate's table
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the slice figure, drawn inline
