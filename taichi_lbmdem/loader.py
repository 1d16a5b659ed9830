"""Load a scene file and apply ``--set key=value`` overrides to its ``Params``."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import typing
from pathlib import Path

from .errors import ConfigError
from .scene import Scene


def load_scene_module(path: str):
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"scene file {path!r} not found; give a path such as scenes/poiseuille.py")
    name = f"taichi_lbmdem_scene_{p.stem}"
    spec = importlib.util.spec_from_file_location(name, p)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    for attr in ("Params", "build"):
        if not hasattr(module, attr):
            raise ConfigError(f"scene file {path} defines no {attr}; a scene defines a Params dataclass and build(params)")
    if not dataclasses.is_dataclass(module.Params):
        raise ConfigError(f"scene file {path}: Params must be a dataclass")
    return module


def _convert(key: str, text: str, kind):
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
            value = float(text)
            if value != int(value):
                raise ValueError(text)
            return int(value)
        if kind in (float, "float"):
            return float(text)
        if kind in (str, "str"):
            return text
        if origin is tuple or kind in ("tuple", "tuple[float, float]"):
            return tuple(float(v) for v in text.strip("()[] ").split(","))
    except ValueError:
        raise ConfigError(f"--set {key}={text}: not a valid {getattr(kind, '__name__', kind)}") from None
    return text


def apply_overrides(params_type, overrides: list[str]):
    """Params with `key=value` overrides applied; unknown keys are rejected with the valid list."""
    fields = {f.name: f for f in dataclasses.fields(params_type)}
    hints = typing.get_type_hints(params_type)
    values = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        if key not in fields:
            raise ConfigError(f"--set {key}: unknown scene parameter; valid keys: {', '.join(fields)}")
        values[key] = _convert(key, text.strip(), hints.get(key, fields[key].type))
    return params_type(**values)


def build_scene(path: str, overrides: list[str] | None = None) -> tuple[Scene, dict]:
    module = load_scene_module(path)
    params = apply_overrides(module.Params, overrides or [])
    scene = module.build(params)
    if not isinstance(scene, Scene):
        raise ConfigError(f"scene file {path}: build() must return a taichi_lbmdem.scene.Scene")
    scene.params = dataclasses.asdict(params)
    return scene, scene.params
