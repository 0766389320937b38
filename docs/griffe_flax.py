"""A griffe extension for the API reference: classes made by ``flax.struct.dataclass`` (reachsafe's immutable
pytrees) get the ``__init__`` that decorator makes, as griffe does for ``dataclasses.dataclass``, so that
their documented parameters match their signature."""

import griffe

FLAX = "flax.struct.dataclass"


def flax_dataclass(cls) -> bool:
    return any(getattr(d.value, "canonical_path", str(d.value)).startswith(FLAX) for d in cls.decorators)


def fields(cls) -> list:
    out = {}
    for parent in [*reversed(cls.mro()), cls] if cls.bases else [cls]:
        if not isinstance(parent, griffe.Class) or not flax_dataclass(parent):
            continue
        for member in parent.members.values():
            if member.is_attribute and not member.is_alias and member.annotation is not None and \
                    "property" not in member.labels and "ClassVar" not in str(member.annotation):
                out[member.name] = member
    return list(out.values())


class FlaxDataclasses(griffe.Extension):
    def on_package(self, *, pkg, **kwargs):
        self.visit(pkg, set())

    def visit(self, obj, seen):
        if obj.path in seen:
            return
        seen.add(obj.path)
        if isinstance(obj, griffe.Class) and flax_dataclass(obj) and "__init__" not in obj.members:
            try:
                parameters = [griffe.Parameter(f.name, annotation=f.annotation, default=f.value,
                                               kind=griffe.ParameterKind.positional_or_keyword) for f in fields(obj)]
            except ValueError:
                parameters = []
            self_ = griffe.Parameter("self", kind=griffe.ParameterKind.positional_or_keyword)
            obj.set_member("__init__", griffe.Function("__init__", lineno=0, endlineno=0, parent=obj,
                                                       parameters=griffe.Parameters(self_, *parameters),
                                                       returns="None"))
        for member in obj.members.values():
            if not member.is_alias and (member.is_module or member.is_class):
                self.visit(member, seen)
