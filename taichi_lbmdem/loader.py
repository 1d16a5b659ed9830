"""Load a scene file and apply ``--set key=value`` overrides to its ``Params``."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import sys
import traceback
import types
import typing
from pathlib import Path

from . import units
from .errors import ConfigError
from .scene import Scene


def load_scene_module(path: str):
    """Execute a scene file as a Python module. Whatever goes wrong in it (a syntax error, an
    exception at import) is reported as one line naming the file, the line and the error."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"scene file {path!r} not found; give a path such as scenes/poiseuille.py")
    if p.suffix != ".py":
        raise ConfigError(f"scene file {path} is not a .py file; a scene is a Python file (see scenes/poiseuille.py)")
    name = f"taichi_lbmdem_scene_{p.stem}"
    spec = importlib.util.spec_from_file_location(name, p)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except SyntaxError as exc:
        raise ConfigError(f"scene file {path}, line {exc.lineno}: syntax error: {exc.msg}; fix the file") from None
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 (any error in the user's file becomes its one-line report)
        raise ConfigError(f"scene file {path} raised {_describe(exc, p)} when imported; fix the file") from None
    for attr in ("Params", "build"):
        if not hasattr(module, attr):
            raise ConfigError(f"scene file {path} defines no {attr}; "
                              "a scene defines a Params dataclass and build(params)")
    if not dataclasses.is_dataclass(module.Params):
        raise ConfigError(f"scene file {path}: Params must be a dataclass")
    return module


def _describe(exc: BaseException, path: Path) -> str:
    """'ValueError: message (line N)', N the deepest line of the scene file in the traceback."""
    frames = traceback.extract_tb(exc.__traceback__)
    lines = [frame.lineno for frame in frames if Path(frame.filename).resolve() == path.resolve()]
    where = f" (line {lines[-1]})" if lines else ""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}{where}" if text else f"{type(exc).__name__}{where}"


def _convert(key: str, text: str, kind, option: str = "--set"):
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(kind):
        # an optional field (``float | None``): "none" gives None, anything else the other type
        if text.lower() in ("none", "null"):
            return None
        (kind,) = [arg for arg in typing.get_args(kind) if arg is not type(None)]
        origin = typing.get_origin(kind)
    try:
        if kind is bool or kind == "bool":
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if kind in (int, "int"):
            value = _finite(key, text, option)
            if value != int(value):
                raise ValueError(text)
            return int(value)
        if kind in (float, "float"):
            return _finite(key, text, option)
        if kind in (str, "str"):
            return text
        if origin is tuple or kind in ("tuple", "tuple[float, float]"):
            return tuple(_finite(key, v, option) for v in text.strip("()[] ").split(","))
    except ConfigError:
        raise
    except ValueError:
        raise ConfigError(f"{option} {key}={text}: not a valid {getattr(kind, '__name__', kind)}") from None
    return text


def _finite(key: str, text: str, option: str = "--set") -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ConfigError(f"{option} {key}={text}: not a finite number; give a value such as {key}=1.5")
    return value


def apply_overrides(params_type, overrides: list[str], option: str = "--set"):
    """Params with `key=value` overrides applied; unknown keys are rejected with the valid list.
    option: the command-line option the overrides came from, which the messages name."""
    fields = {f.name: f for f in dataclasses.fields(params_type)}
    hints = typing.get_type_hints(params_type)
    values = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{option} {item!r}: expected key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        if key not in fields:
            raise ConfigError(f"{option} {key}: unknown scene parameter; valid keys: {', '.join(fields)}")
        values[key] = _convert(key, text.strip(), hints.get(key, fields[key].type), option)
    try:
        return params_type(**values)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 (a Params __post_init__ refusing values)
        raise ConfigError(f"{option}: the scene's Params refused the values ({type(exc).__name__}: {exc})") from None


def build_scene(path: str, overrides: list[str] | None = None, option: str = "--set") -> tuple[Scene, dict]:
    """The scene file's Scene with `key=value` overrides (named ``option`` in messages), and its
    resolved parameters (also ``scene.params``). A scene file's ``SI_PARAMETERS`` (a dict of
    :class:`~taichi_lbmdem.units.SIParameter`) names SI fields that replace lattice fields: an
    override of both is refused, even at the lattice field's default."""
    module = load_scene_module(path)
    params = apply_overrides(module.Params, overrides or [], option)
    si_fields = getattr(module, "SI_PARAMETERS", None)  # SI alternatives of lattice fields (units.SIParameter)
    if si_fields:
        given = {item.split("=", 1)[0].strip() for item in overrides or []}
        units.check_si_fields(params, si_fields, given)
    try:
        scene = module.build(params)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 (any error in the user's build() becomes its one-line report)
        raise ConfigError(f"scene file {path}: build() raised {_describe(exc, Path(path))}; "
                          "check the --set values or fix the file") from None
    if not isinstance(scene, Scene):
        raise ConfigError(f"scene file {path}: build() must return a taichi_lbmdem.scene.Scene")
    scene.params = dataclasses.asdict(params)
    return scene, scene.params
