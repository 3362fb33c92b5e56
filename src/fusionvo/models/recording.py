"""Nets that remember how they were built: ``net.init_kwargs`` is what rebuilds them (checkpoint meta)."""

from __future__ import annotations

import functools
import inspect
from typing import Any


class RecordsInitKwargs:
    """Mixin: after construction ``self.init_kwargs`` holds every constructor argument by name — those
    passed and the defaults of each ``__init__`` along the class's MRO — so that
    ``type(net)(**net.init_kwargs)`` builds the same architecture. The outermost ``__init__`` records."""

    init_kwargs: dict[str, Any]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _recording(cls.__dict__["__init__"])  # type: ignore[method-assign]


def _named_arguments(init: Any, self: Any, args: tuple, kwargs: dict) -> dict[str, Any]:
    signature = inspect.signature(init)
    bound = signature.bind(self, *args, **kwargs)
    named: dict[str, Any] = {}
    for name, value in list(bound.arguments.items())[1:]:  # [0] is self
        if signature.parameters[name].kind is inspect.Parameter.VAR_KEYWORD:
            named.update(value)
        else:
            named[name] = value
    return named


def _defaults(cls: type) -> dict[str, Any]:
    """The default of every named constructor argument along ``cls``'s MRO (the nearest class wins)."""
    defaults: dict[str, Any] = {}
    for klass in cls.__mro__:
        if not (isinstance(klass, type) and issubclass(klass, RecordsInitKwargs)) or "__init__" not in klass.__dict__:
            continue
        for param in inspect.signature(inspect.unwrap(klass.__dict__["__init__"])).parameters.values():
            if param.default is not param.empty:
                defaults.setdefault(param.name, param.default)
    return defaults


def _recording(init: Any) -> Any:
    @functools.wraps(init)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
        if "init_kwargs" not in self.__dict__:
            recorded = {**_defaults(type(self)), **_named_arguments(init, self, args, kwargs)}
            object.__setattr__(self, "init_kwargs", recorded)  # before nn.Module.__init__: a plain attribute
        init(self, *args, **kwargs)

    return wrapper
