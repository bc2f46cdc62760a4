"""Scenes with a microscale model of the user's own: ``model = "microscale"``.

::

    model = "microscale"

    [microscale]
    model = "my_model.py:make_model"   # a Python file (relative to the scene file's folder)
                                       # and the callable in it that builds the model
    boundary_term = false              # the model's Q in the balance, div σ = Q (optional)
    [microscale.parameters]            # keyword arguments of that callable (optional)
    G = 0.01                           # kPa

``make_model(points, **parameters)`` gets this rank's Gauss points
(``fenicsfiber.coupling.GaussPoints``: ``count``, ``keys``, ``cells``, ``positions``) and returns a
``fenicsfiber.problem.protocols.MicroscaleModel`` at ``points.count`` points (stress in
kPa).  ``[material]`` is optional: a continuum energy of any type that the problem adds
at the macro scale (the matrix), with the scene's volumetric rule.

The file is read once, when the scene is: its bytes are what runs and what the scene's
fingerprint holds, with the bytes of every module its globals reach once it has run
(transitively; an import inside a function body is not seen) that is no installed
package, the standard library or this package: a plug-in split over files next to it
reuses a saved run only with the same sources of all of them.  Its folder goes first on
``sys.path`` (as a script's does), so those files import as they would beside a script.
Its callable and parameters are checked then, before anything is built.  A model that is a
``RestartableModel`` is checkpointed like the networks; any other runs without
checkpoints (the runner says so).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.abc
import importlib.util
import inspect
import site
import sys
import sysconfig
import types
from pathlib import Path

from fenicsfiber.errors import SceneError
from fenicsfiber.provenance import normalised

#: Plug-in modules already run, by (resolved path, source digest): a sweep or a second
#: parse of one scene runs the file once.
_MODULES: dict[tuple[str, str], types.ModuleType] = {}


@dataclasses.dataclass(frozen=True)
class MicroscaleSpec:
    """The ``[microscale]`` section, resolved: ``model`` as the scene names it, ``path``
    the file it names, ``source_digest`` a sha256 of that file's bytes as read (the
    fingerprint holds all but ``path``: a moved project reuses its saved runs)."""

    model: str
    path: str
    source_digest: str
    parameters: dict = dataclasses.field(default_factory=dict)
    #: module name -> sha256 of its file, for the plug-in's own modules it reaches (above)
    imports: dict = dataclasses.field(default_factory=dict)
    #: the balance div σ = Q with the Q the model's reports carry (docs/model.md §3)
    boundary_term: bool = False

    @property
    def callable_name(self) -> str:
        return self.model.rpartition(":")[2]

    def factory(self):
        """The callable that builds the model (from the source the digest is of)."""
        return getattr(_MODULES[(self.path, self.source_digest)], self.callable_name)

    def build(self, points):
        """The model at this rank's Gauss points ``points``; SceneError (naming the
        section) where the callable fails or returns something else than a model."""
        from fenicsfiber.problem.protocols import MicroscaleModel

        try:
            model = self.factory()(points, **self.parameters)
        except Exception as err:  # the plug-in's own checks of its parameters, say
            raise SceneError(f"microscale.model: {self.model}(…) raised {type(err).__name__}: {err}") from err
        if not isinstance(model, MicroscaleModel):
            missing = [name for name in ("points", "evaluate", "commit", "rollback", "rebase", "rebases_left")
                       if not hasattr(model, name)]  # only to word the error
            raise SceneError(f"microscale.model: {self.model} returned an object of type {type(model).__name__!r}, "
                             f"which is no MicroscaleModel (missing: {', '.join(missing)})")
        if model.points != points.count:
            raise SceneError(f"microscale.model: {self.model} returned a model at {model.points} points; this "
                             f"rank has {points.count} (points.count)")
        return model


#: The [microscale] keys and their defaults (None: required, or a table of the callable's).
SECTION_KEYS = {"model": None, "boundary_term": False, "parameters": None}


def parse_microscale_section(model: str, raw: dict, base: Path) -> MicroscaleSpec | None:
    """The scene's ``[microscale]`` (file names relative to ``base``, the scene file's
    folder), loaded and checked; None for the other models."""
    if model != "microscale":
        if "microscale" in raw:
            raise SceneError("[microscale] is only for model = 'microscale'")
        return None
    section = raw.get("microscale")
    if not isinstance(section, dict):
        raise SceneError("missing section [microscale] (model = \"file.py:callable\") for model 'microscale'")
    unknown = set(section) - set(SECTION_KEYS)
    if unknown:
        raise SceneError(f"microscale: unknown key(s) {sorted(unknown)}; allowed: {sorted(SECTION_KEYS)}")
    boundary_term = section.get("boundary_term", False)
    if not isinstance(boundary_term, bool):
        raise SceneError(f"microscale.boundary_term must be true or false, got {boundary_term!r}")
    named, parameters = section.get("model"), section.get("parameters", {})
    if not isinstance(named, str) or named.count(":") != 1 or not all(named.split(":")):
        raise SceneError(f"microscale.model must be \"file.py:callable\" (a Python file relative to the scene "
                         f"file's folder, the callable in it that builds the model), got {named!r}")
    if not isinstance(parameters, dict):
        raise SceneError("microscale.parameters must be a table of the callable's keyword arguments")
    for key, value in parameters.items():
        try:
            normalised(value)  # what the fingerprint holds
        except TypeError:
            raise SceneError(f"microscale.parameters.{key} must be a number, string, boolean, or an array or "
                             f"table of them, got {value!r}") from None
    file, name = named.split(":")
    path = (base / file).resolve()
    try:
        source = path.read_bytes()
    except OSError as err:
        raise SceneError(f"microscale.model: cannot read {path} (relative to the scene file's folder "
                         f"{base}): {err.strerror or err}") from None
    digest = hashlib.sha256(source).hexdigest()[:16]
    module = _module(path, source, digest)
    factory = getattr(module, name, None)
    if not callable(factory):
        raise SceneError(f"microscale.model: {file} has no callable {name!r}")
    try:
        inspect.signature(factory).bind(None, **parameters)
    except TypeError as err:
        raise SceneError(f"microscale.parameters: {err} ({name}{inspect.signature(factory)} takes the Gauss "
                         "points, then these)") from None
    except ValueError:  # a callable without a signature (a builtin): nothing to check
        pass
    return MicroscaleSpec(model=named, path=str(path), source_digest=digest, parameters=dict(parameters),
                          imports=_local_imports(module), boundary_term=boundary_term)


def _module(path: Path, source: bytes, digest: str) -> types.ModuleType:
    """The plug-in file run as a module, once per source."""
    key = (str(path), digest)
    if key not in _MODULES:
        spec = importlib.util.spec_from_file_location(f"{_PLUGIN_PREFIX}{digest}", path,
                                                      loader=_DigestedSource(str(path), source))
        module = importlib.util.module_from_spec(spec)
        sys.modules[module.__name__] = module  # dataclasses and pickling look their module up
        if str(path.parent) not in sys.path:  # its neighbours import as beside a script
            sys.path.insert(0, str(path.parent))
        try:
            spec.loader.exec_module(module)
        except Exception as err:
            del sys.modules[module.__name__]
            raise SceneError(f"microscale.model: running {path} failed: {type(err).__name__}: {err}") from err
        _MODULES[key] = module
    return _MODULES[key]


class _DigestedSource(importlib.abc.InspectLoader):
    """A loader of the bytes that were read and digested (the fingerprint's), not of the
    file read again (it may have been edited since) or of a cached bytecode file."""

    def __init__(self, path: str, source: bytes):
        self.path, self.source = path, source

    def get_source(self, fullname: str) -> str:
        return self.source.decode()

    def get_code(self, fullname: str):
        return compile(self.source, self.path, "exec", dont_inherit=True)


_PLUGIN_PREFIX = "fenicsfiber_plugin_"

#: Where installed code lies: what it runs is the environment's, as for the built-in models.
_INSTALLED = tuple({Path(p).resolve() for p in (*(sysconfig.get_paths()[k] for k in ("stdlib", "platstdlib", "purelib",
                                                                                      "platlib")),
                                                  *site.getsitepackages(), site.getusersitepackages())})

#: sha256 of each plug-in source file by path, as first read in this process: the code a
#: process runs is the code it imported then, whatever is edited later (code_version alike).
_FILE_DIGESTS: dict[str, str] = {}


def _local_imports(module: types.ModuleType) -> dict[str, str]:
    """Module name -> sha256 of its file for the modules ``module``'s globals reach (the
    modules it imported and those of the functions and classes it imported from them),
    transitively, that are the user's own: no installed package, no standard library, not
    this package, not a plug-in file itself (its digest is the spec's)."""
    found: dict[str, str] = {}
    pending = [module]
    while pending:
        for value in list(vars(pending.pop()).values()):
            other = _source_module(value)
            if other is None or other.__name__ in found or not _is_users_own(other):
                continue
            file = str(Path(other.__file__).resolve())
            if file not in _FILE_DIGESTS:
                _FILE_DIGESTS[file] = hashlib.sha256(Path(file).read_bytes()).hexdigest()[:16]
            found[other.__name__] = _FILE_DIGESTS[file]
            pending.append(other)
    return dict(sorted(found.items()))


def _source_module(value) -> types.ModuleType | None:
    """``value`` if a module, else the module it (a function, class or instance) comes
    from, if imported; None for an object whose attribute lookup raises (a lazy proxy)."""
    if issubclass(type(value), types.ModuleType):  # type(), not isinstance: no attribute lookup
        return value
    try:
        return sys.modules.get(str(getattr(value, "__module__", "")))
    except Exception:  # noqa: BLE001 - any object may sit in a plug-in's globals
        return None


def _is_users_own(module: types.ModuleType) -> bool:
    name = module.__name__
    top = name.partition(".")[0]
    if top in sys.stdlib_module_names or top == "fenicsfiber" or name.startswith(_PLUGIN_PREFIX):
        return False
    file = getattr(module, "__file__", None)  # None for builtins and namespace packages
    if not file or not file.endswith(".py") or not Path(file).is_file():
        return False
    return not any(Path(file).resolve().is_relative_to(root) for root in _INSTALLED)


def microscale_material(scene, domain):
    """The scene's plug-in at the Gauss points of ``domain``, its ``[material]`` the matrix."""
    from fenicsfiber.coupling import gauss_points, plug_in

    points = gauss_points(domain)
    return plug_in(domain, scene.microscale.build(points), matrix=scene.material, points=points,
                   boundary_term=scene.microscale.boundary_term)
