"""Named entries of one kind (case studies, grey-box models, effects), each name registered once."""

from reachsafe.errors import ReachsafeError


class Registry(dict):
    """A dict of entries by their ``name``; ``register`` refuses a name that is taken."""

    def __init__(self, kind: str):
        super().__init__()
        self.kind = kind

    def register(self, entry):
        """Add ``entry`` under ``entry.name``; returns it."""
        if entry.name in self:
            article = "an" if self.kind[0] in "aeiou" else "a"
            raise ReachsafeError(f"{article} {self.kind} named {entry.name!r} is already registered")
        self[entry.name] = entry
        return entry
