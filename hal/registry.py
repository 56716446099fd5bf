"""Pick a backend by name, the way ``can.Bus(interface=...)`` picks an interface.

A backend registers itself either by calling ``register()`` at import time or, for backends that
live in another package, through the ``hydrotrack.hal`` entry-point group (``plant_emulator``
declares ``embedded`` there), so ``hal`` never imports the packages that implement it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from importlib import import_module
from importlib.metadata import entry_points
from pkgutil import iter_modules
from typing import Any

from hal.backend import HalBackend
from hal.errors import HalConfigError, HalOpenError

ENTRY_POINT_GROUP = "hydrotrack.hal"
#: Entry points that start the emulator a backend talks to, for one run (``open_backend``'s ``spawn``).
SPAWN_GROUP = "hydrotrack.hal.spawn"
#: The plant model's analysis face (``load_plant_params``, ``linearise``) for the daemon's design tools.
PLANT_MODEL_GROUP = "hydrotrack.plant_model"

_BACKENDS: dict[str, type[HalBackend]] = {}


def register(name: str, cls: type[HalBackend]) -> None:
    """Make ``cls`` available as backend ``name``. Re-registering the same class is harmless."""
    existing = _BACKENDS.get(name)
    if existing is not None and existing is not cls:
        raise HalConfigError(f"HAL backend name {name!r} already taken by {existing.__qualname__}")
    _BACKENDS[name] = cls


def _from_entry_points(name: str) -> type[HalBackend] | None:
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            cls = ep.load()
            register(name, cls)
            return cls
    return None


def _from_builtins(name: str) -> type[HalBackend] | None:
    """Built-in backends in ``hal/backends/`` register themselves on import; import on first use."""
    if name.isidentifier():
        try:
            import_module(f"hal.backends.{name}")
        except ModuleNotFoundError as err:
            if err.name not in (f"hal.backends.{name}", "hal.backends"):
                raise  # the backend module exists but one of its own imports is missing
    return _BACKENDS.get(name)


def available() -> list[str]:
    """Every backend name there is: registered, declared by an entry point, or built in
    (``hal/backends/<name>.py``, listed without importing it)."""
    names = set(_BACKENDS)
    names.update(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))
    import hal.backends

    names.update(m.name for m in iter_modules(hal.backends.__path__) if not m.name.startswith("_"))
    return sorted(names)


def backend_class(name: str) -> type[HalBackend]:
    cls = _BACKENDS.get(name) or _from_entry_points(name) or _from_builtins(name)
    if cls is None:
        raise HalConfigError(f"unknown HAL backend {name!r}; available: {', '.join(available()) or 'none'}")
    return cls


def in_process_plant() -> str:
    """The name of a backend whose plant runs in this process (``takes_plant_options``): analysis
    that must change the plant itself (the certificate's lap-free hold) asks for one by capability."""
    for name in available():
        try:
            if backend_class(name).takes_plant_options:
                return name
        except HalConfigError:
            continue
    raise HalConfigError("no HAL backend runs its plant in this process (is plant_emulator installed?)")


def plant_options(name: str, options: Mapping[str, Any]) -> Mapping[str, Any]:
    """The plant options a configured backend runs its plant with: its own options where the plant
    is in process, the ``spawn`` options where it starts an emulator for the run, else none (a
    machine, or an emulator started by someone else)."""
    if backend_class(name).takes_plant_options:
        return options
    spawn = options.get("spawn")
    return spawn if isinstance(spawn, Mapping) else {}


def create(name: str, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> HalBackend:
    """Construct (not open) the backend called ``name``."""
    return backend_class(name)(axes, options, sample_period_s)


def spawn_emulator(name: str, axes: Sequence[str], plant: Mapping[str, Any], options: Mapping[str, Any],
                   sample_period_s: float) -> tuple[dict[str, Any], Callable[[], None]]:
    """Start, on loopback, the emulator a backend called ``name`` talks to, for someone else to
    connect to (``make demo`` hands it to a daemon process): (the backend options that reach it,
    a function that stops it). ``options``: ``lockstep`` (default True), ``watchdog_ms``."""
    return _spawner(name)(list(axes), dict(plant), dict(options), sample_period_s)


def plant_model() -> Any:
    """The plant model's analysis face, registered by the package that owns the physics (the
    ``hydrotrack.plant_model`` entry point): ``load_plant_params(plant_config, plant_set)`` and
    ``linearise(params, x_m, v_m_per_s)``."""
    for ep in entry_points(group=PLANT_MODEL_GROUP):
        return ep.load()
    raise HalConfigError(f"no plant model registered in the {PLANT_MODEL_GROUP!r} entry points "
                         "(is plant_emulator installed?)")


def _spawner(name: str):
    for ep in entry_points(group=SPAWN_GROUP):
        if ep.name == name:
            return ep.load()
    raise HalConfigError(f"HAL backend {name!r} cannot start an emulator for the run (nothing registered in "
                         f"the {SPAWN_GROUP!r} entry points; is plant_emulator installed?)")


def open_backend(name: str, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float,
                 before_open: Callable[[HalBackend], object] | None = None) -> HalBackend:
    """Construct and open the backend called ``name``: the one way every caller opens one.

    With a ``spawn`` option (a mapping of ``PLANT_OPTIONS``), the emulator the backend talks to is
    started first, on loopback, by the spawner the emulator package registers for ``name``
    (``hydrotrack.hal.spawn`` entry points). It returns the options that reach the process
    (given options win) and a closer; the backend owns it, so ``close()`` stops the process, and a
    backend that fails to open stops it at once.
    """
    opts = dict(options)
    spawn = opts.pop("spawn", None)
    stop = None
    if spawn is not None:
        if not isinstance(spawn, Mapping):
            raise HalConfigError(f"HAL backend {name!r}: option spawn must be a mapping of plant options")
        spawner = _spawner(name)
        try:
            reach, stop = spawner(list(axes), dict(spawn), opts, sample_period_s)
        except (OSError, RuntimeError, ValueError) as err:  # the process did not start, or bad plant options
            raise HalOpenError(f"HAL backend {name!r}: the emulator for the run did not start: {err}") from err
        opts = {**reach, **opts}
    try:
        backend = create(name, axes, opts, sample_period_s)
    except BaseException:
        if stop is not None:
            stop()
        raise
    if stop is not None:
        backend.own(stop)
    try:
        if before_open is not None:
            before_open(backend)
        backend.open()
    except BaseException:
        backend.close()
        raise
    return backend
