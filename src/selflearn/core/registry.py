"""One registry per kind of component: a component is one file that registers itself.

A registry maps a name (``"pprop"``, ``"oua"``, ``"fetch-known"``, ``"pgp"``) to an :class:`Entry`: the
object that builds the component (a class or a factory function), its parameter model (a frozen
pydantic model: defaults, validation, one-line errors), a one-line description, and free-form
``info`` saying what the component is valid for (``{"actions": ("discrete",)}``, ``{"role": "base"}``).

Adding a component is adding one module that does::

    from selflearn.rl.memory.registry import MEMORIES

    class MyParams(ComponentParams):
        width: int = Field(4, ge=1)

    @MEMORIES.register("mine", params=MyParams, description="my sampler", role="base")
    class MySampler: ...

Registries discover their components by importing every module of the packages they were told to
scan (``discover=("selflearn.rl.memory",)``) on the first lookup of a name not registered yet (and on
any listing), so a new file in such a package is found without editing any list, and looking up a
component that is already registered imports nothing more. A component outside the package is named ``"module:Name"``: the module is
imported (which runs its ``register`` calls) and ``Name`` is either a registered name or the attribute
itself, wrapped in an entry on the fly (its ``Params`` attribute, if any, is its parameter model).

This module sits at the bottom of the layer order with :mod:`selflearn.core.errors`; it imports nothing
of selflearn's own but errors.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar, get_args

from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator

from selflearn.core.errors import UserError, unknown

T = TypeVar("T")


def booleans_stay_booleans(model: type[BaseModel], value: Any, info: ValidationInfo) -> Any:
    """A ``field_validator("*", mode="before")`` body: ``lr = true`` or ``end_on_success = 1`` in a TOML file is
    a mistake that pydantic's lax mode would turn into 1.0 or True; refuse it (strings such as "true" from a
    command line still convert)."""
    annotation = model.model_fields[info.field_name].annotation
    is_bool = annotation is bool or bool in get_args(annotation)
    if isinstance(value, bool) and not is_bool:
        raise ValueError(f"must be a number, not the boolean {str(value).lower()}")
    if is_bool and isinstance(value, (int, float)) and not isinstance(value, bool):
        raise ValueError(f"must be true or false, not the number {value}")
    return value


class ComponentParams(BaseModel):
    """Base of every component's parameter model: frozen, unknown keys refused, floats finite.

    ``flat_names`` maps a field to the name it has in a flat config (``{"sigma": "ou_sigma"}``): the
    key users write in TOML, on the command line or as a keyword when the component's own name is not
    spelled out. A field without an entry keeps its own name."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    flat_names: ClassVar[dict[str, str]] = {}

    @field_validator("*", mode="before")
    @classmethod
    def _booleans_stay_booleans(cls, value: Any, info: ValidationInfo) -> Any:
        return booleans_stay_booleans(cls, value, info)

    @classmethod
    def flat_keys(cls) -> dict[str, str]:
        """flat key -> field, for every field of the model."""
        return {cls.flat_names.get(f, f): f for f in cls.model_fields}


class NoParams(ComponentParams):
    """The parameter model of a component without parameters."""


def describe_validation_error(exc: ValidationError, model: type[BaseModel] | None = None, where: str = "") -> str:
    """One line for the first problem of a pydantic ValidationError (``where``: whose parameters)."""
    err = exc.errors()[0]
    field_loc = ".".join(str(x) for x in err.get("loc", ()) if not isinstance(x, int))
    msg = str(err.get("msg", "invalid value"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if err.get("type") == "extra_forbidden":
        valid = ", ".join(model.model_fields) if model is not None else ""
        return (f"unknown key {field_loc!r}" + (f" for {where}" if where else "")
                + (f"; valid keys: {valid}" if valid else "; this component takes no parameters"))
    loc = f"{where}.{field_loc}" if where and field_loc else (where or field_loc)
    if not loc:
        return msg
    return f"bad value for {loc}: {msg} (got {err.get('input')!r})"


@dataclass(frozen=True)
class Entry(Generic[T]):
    """One registered component."""

    kind: str
    name: str
    obj: T
    params: type[ComponentParams] = NoParams
    description: str = ""
    info: Mapping[str, Any] = field(default_factory=dict)

    def make_params(self, values: Mapping[str, Any] | BaseModel | None = None) -> ComponentParams:
        """The validated parameter model from a dict (missing keys take their defaults)."""
        if isinstance(values, self.params):
            return values
        if isinstance(values, BaseModel):
            values = values.model_dump()
        try:
            return self.params(**dict(values or {}))
        except ValidationError as exc:
            raise UserError(describe_validation_error(exc, self.params, f"{self.kind} {self.name}")) from None


#: what a ``module:Name`` object must be to stand for a component: a problem in words, or None
Contract = Callable[[Any, Mapping[str, Any]], "str | None"]


def class_with(*methods: str, by_role: Mapping[str, tuple[str, ...]] | None = None) -> Contract:
    """A contract: a class with these methods (``by_role``: other methods for an entry whose info ``role``
    is a key, e.g. the memory registry's transforms)."""

    def check(obj: Any, info: Mapping[str, Any]) -> str | None:
        if not isinstance(obj, type):
            return f"it is a {type(obj).__name__}, not a class"
        wanted = (by_role or {}).get(info.get("role"), methods)
        missing = [m for m in wanted if not callable(getattr(obj, m, None))]
        return f"{obj.__name__} has no {', '.join(missing)}" if missing else None

    return check


def callable_with(*args: str) -> Contract:
    """A contract: a function (or class) that can be called with these positional arguments."""

    def check(obj: Any, info: Mapping[str, Any]) -> str | None:
        if not callable(obj):
            return f"it is a {type(obj).__name__}, not callable"
        try:
            inspect.signature(obj).bind(*args)
        except TypeError:
            return f"it cannot be called as {getattr(obj, '__name__', 'it')}({', '.join(args)})"
        except ValueError:  # no signature to read (some builtins): trust it
            pass
        return None

    return check


class Registry(Generic[T]):
    """Name -> :class:`Entry` for one kind of component (see the module docstring). ``contract`` checks an
    object named ``module:Name`` before it is used (``what`` says in words what a component is)."""

    def __init__(self, kind: str, discover: tuple[str, ...] = (), contract: Contract | None = None, what: str = ""):
        self.kind = kind
        self._entries: dict[str, Entry[T]] = {}
        self._discover = list(discover)
        self._discovered: set[str] = set()
        self.contract, self.what = contract, what

    # -- registering -------------------------------------------------------------------------------
    def register(self, name: str, *, params: type[ComponentParams] = NoParams, description: str = "",
                 **info: Any) -> Callable[[T], T]:
        """Decorator: ``@REGISTRY.register("name", params=P, description="...", key=value)``."""

        def deco(obj: T) -> T:
            self.add(name, obj, params=params, description=description, **info)
            return obj

        return deco

    def add(self, name: str, obj: T, *, params: type[ComponentParams] = NoParams, description: str = "",
            **info: Any) -> Entry[T]:
        if not name or ":" in name:
            raise ValueError(f"{self.kind} name {name!r} must be non-empty and contain no ':'")
        old = self._entries.get(name)
        if old is not None and _qualname(old.obj) != _qualname(obj):
            raise ValueError(f"{self.kind} {name!r} is registered twice ({_qualname(old.obj)} and {_qualname(obj)})")
        entry = Entry(self.kind, name, obj, params, description or _first_line(obj), dict(info))
        self._entries[name] = entry
        return entry

    def discover(self, *packages: str) -> None:
        """Also scan these packages (imported on the next lookup)."""
        for p in packages:
            if p not in self._discover:
                self._discover.append(p)

    # -- looking up --------------------------------------------------------------------------------
    def get(self, name: str) -> Entry[T]:
        """The entry for a registered name or a ``module:Name`` reference; unknown is one UserError."""
        if not isinstance(name, str) or not name:
            raise UserError(f"a {self.kind} name must be a non-empty string; choose one of: {', '.join(self.names())}")
        if ":" in name:
            return self._external(name)
        if name in self._entries:  # already registered: no scan (a scan may import heavy modules, e.g. torch)
            return self._entries[name]
        self._scan()
        if name not in self._entries:
            raise unknown(self.kind, name, self.names())
        return self._entries[name]

    def __contains__(self, name: object) -> bool:
        if not isinstance(name, str):
            return False
        if ":" in name:
            try:
                self._external(name)
                return True
            except UserError:
                return False
        if name not in self._entries:
            self._scan()
        return name in self._entries

    def names(self, **where: Any) -> list[str]:
        """Registered names in registration order, optionally only those whose info matches ``where``."""
        return [e.name for e in self.entries(**where)]

    def entries(self, **where: Any) -> list[Entry[T]]:
        self._scan()
        out = list(self._entries.values())
        for k, v in where.items():
            out = [e for e in out if e.info.get(k) == v]
        return out

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    # -- internals ---------------------------------------------------------------------------------
    def _scan(self) -> None:
        for package in self._discover:
            if package in self._discovered:
                continue
            self._discovered.add(package)
            pkg = importlib.import_module(package)
            for mod in pkgutil.iter_modules(getattr(pkg, "__path__", []), prefix=package + "."):
                if not mod.name.rsplit(".", 1)[-1].startswith("_"):
                    importlib.import_module(mod.name)

    def _external(self, ref: str) -> Entry[T]:
        module_name, _, attr = ref.rpartition(":")
        if not module_name or not attr:
            raise UserError(f"{self.kind} reference {ref!r} must look like module:Name")
        if module_name.startswith("."):  # importlib raises TypeError for a relative name without a package
            raise UserError(f"cannot import module {module_name!r} for {self.kind} {ref!r}: a relative module name "
                            f"has no package to be relative to; give the full module path "
                            f"(e.g. mypackage.{module_name.lstrip('.')}:{attr})")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise UserError(f"cannot import module {module_name!r} for {self.kind} {ref!r}: {exc}") from None
        if attr in self._entries and _qualname(self._entries[attr].obj).startswith(module_name + "."):
            return self._entries[attr]
        for entry in self._entries.values():  # the module registered the object under another name
            if getattr(entry.obj, "__name__", None) == attr and getattr(entry.obj, "__module__", None) == module_name:
                return entry
        if not hasattr(module, attr):
            raise UserError(f"module {module_name!r} has no {attr!r}; a {self.kind} reference is module:Name")
        obj = getattr(module, attr)
        params = getattr(obj, "Params", NoParams)
        if not (isinstance(params, type) and issubclass(params, ComponentParams)):
            params = NoParams
        info = dict(getattr(obj, "registry_info", {}) or {})
        problem = self.contract(obj, info) if self.contract is not None else None
        if problem:
            a = "an" if self.kind[0] in "aeiou" else "a"
            raise UserError(f"{ref!r} is not {a} {self.kind}: {problem}" + (f"; {a} {self.kind} is {self.what}" if self.what else ""))
        return Entry(self.kind, ref, obj, params, _first_line(obj), info)


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _first_line(obj: Any) -> str:
    doc = (getattr(obj, "__doc__", None) or "").strip()
    return doc.splitlines()[0] if doc else ""


__all__ = ["ComponentParams", "Contract", "Entry", "NoParams", "Registry", "booleans_stay_booleans", "callable_with", "class_with",
           "describe_validation_error"]
