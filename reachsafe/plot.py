"""Figures of any study (``reachsafe.plotting``): slices of E_spec(d), the certified area against d, and a
falsification's convergence.

Examples
--------
>>> from reachsafe import plot
>>> sorted(plot.__all__)
['area_curve_figure', 'convergence_figure', 'slice_figure']
"""

from reachsafe.plotting import area_curve_figure, convergence_figure, slice_figure

__all__ = ["area_curve_figure", "convergence_figure", "slice_figure"]
