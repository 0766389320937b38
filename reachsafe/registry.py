"""Named entries of one kind (case studies, grey-box models, effects), each name registered once."""

from reachsafe.errors import ReachsafeError


class Registry(dict):
    """A dict of entries by their ``name``; ``register`` refuses a name that is taken."""

    def __init__(self, kind: str):
        super().__init__()
        self.kind = kind

    def register(self, entry):
        """Add ``entry`` under ``entry.name`` (``register_case``: a ``CaseEntry``, so that ``reachsafe NAME`` runs
        it; ``register_model``: a grey-box ``ModelEntry`` for ``reachsafe identify --model NAME``).

        Parameters
        ----------
        entry
            Anything with a ``name``.

        Returns
        -------
        entry

        Raises
        ------
        ReachsafeError
            The name is taken.

        Examples
        --------
        >>> from reachsafe.cases.quadrotor import VerticalQuadrotor   # registers the quadrotor case
        >>> register_case(CaseEntry("quadrotor", "taken", None))
        Traceback (most recent call last):
        reachsafe.errors.ReachsafeError: a case named 'quadrotor' is already registered
        """
        if entry.name in self:
            article = "an" if self.kind[0] in "aeiou" else "a"
            raise ReachsafeError(f"{article} {self.kind} named {entry.name!r} is already registered")
        self[entry.name] = entry
        return entry
