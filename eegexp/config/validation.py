"""Validation of a composed config: the ranges and choices of the schema's field metadata and
the rules that span keys, each failure a :class:`ConfigError` naming the full key."""

from __future__ import annotations

import dataclasses
import difflib
import re
from typing import Any

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import DictConfig, ListConfig, OmegaConf

from ..core.errors import ConfigError
from .schema import Config, dict_of_dataclass, optional_dataclass
from .tree import head_sessions, phantom_of, reference_session, uses_phantom

BASE_SESSIONS = ("calib", "train", "test")  # every study has them: the paper's three
SESSION_NAME = re.compile(r"^[a-z][a-z0-9_]*$")

SKIP_KEYS = {"out_dir"}  # resolved per stage call (it names the stage); composing without it is fine
_BOUNDS = {"gt": (lambda v, b: v > b, ">"), "ge": (lambda v, b: v >= b, ">="),
           "lt": (lambda v, b: v < b, "<"), "le": (lambda v, b: v <= b, "<=")}


def _check_value(key: str, value: Any, meta: dict) -> None:
    if value is None:
        return
    if isinstance(value, (list, ListConfig)):
        if "len" in meta and len(value) != meta["len"]:
            raise ConfigError(f"{key}: expected {meta['len']} values, got {len(value)} ({list(value)})")
        if "minlen" in meta and len(value) < meta["minlen"]:
            raise ConfigError(f"{key}: needs at least {meta['minlen']} entries")
        for i, v in enumerate(value):
            _check_value(f"{key}[{i}]", v, {k: m for k, m in meta.items() if k not in ("len", "minlen")})
        return
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{key}: {value!r} is not one of {list(meta['choices'])}")
    for name, (ok, sym) in _BOUNDS.items():
        if name in meta and not ok(value, meta[name]):
            raise ConfigError(f"{key}: {value!r} must be {sym} {meta[name]}")


def _walk(schema: type, node: DictConfig, prefix: str) -> None:
    names = {f.name for f in dataclasses.fields(schema)}
    extra = sorted(k for k in node.keys() if k not in names and f"{prefix}{k}" not in SKIP_KEYS)
    if extra:
        raise ConfigError(f"{prefix}{extra[0]}: no such key{_nearest(prefix + str(extra[0]))}")
    for f in dataclasses.fields(schema):
        key = f"{prefix}{f.name}"
        if key in SKIP_KEYS:
            continue
        if OmegaConf.is_missing(node, f.name):
            raise ConfigError(f"{key}: no value given")
        value = node[f.name]
        inner = optional_dataclass(f.type)
        if inner is not None:
            if value is not None:
                _walk(inner, value, key + ".")
            continue
        entry = dict_of_dataclass(f.type)
        if entry is not None:  # a mapping of names to sections (capture.sessions, dataset.splits, ...)
            for name, sub in (value or {}).items():
                _walk(entry, sub, f"{key}.{name}.")
            continue
        _check_value(key, value, dict(f.metadata))


def validate(cfg: DictConfig) -> DictConfig:
    """Check ranges, choices and cross-key rules; raise ConfigError naming the first bad key."""
    for s, sess in cfg.capture.sessions.items():  # a misspelt session is no new one: name the nearest
        if s not in BASE_SESSIONS and OmegaConf.is_missing(sess, "target"):
            near = difflib.get_close_matches(s, list(cfg.capture.sessions), n=2, cutoff=0.6)
            near = [n for n in near if n != s]
            raise ConfigError(f"capture.sessions.{s}: no such session" + (f"; did you mean {near[0]}?" if near else "")
                              + " (a new session, another phantom's, needs target, orientation_limits_deg and n_frames)")
    _walk(Config, cfg, "")
    sessions = cfg.capture.sessions
    for s in BASE_SESSIONS:
        if s not in sessions:
            raise ConfigError(f"capture.sessions: session {s!r} is missing")
    if cfg.session not in sessions:
        raise ConfigError(f"session: {cfg.session!r} is not a session of capture.sessions ({list(sessions)})")
    if sessions.calib.target != "checkerboard":
        raise ConfigError("capture.sessions.calib.target: the calibration session must capture the checkerboard")
    for s in sessions:
        if not SESSION_NAME.match(s):
            raise ConfigError(f"capture.sessions.{s}: a session's name is lower-case letters, digits and _ "
                              "(it names folders and files)")
        if s != "calib" and sessions[s].target != "head":
            raise ConfigError(f"capture.sessions.{s}.target: must be 'head' (only calib films the checkerboard)")
    _validate_phantoms(cfg)
    _validate_splits(cfg)
    _validate_adapt(cfg)
    cal = cfg.calibration
    if cal.n_solve + cal.n_eval > sessions.calib.n_frames:
        raise ConfigError(
            f"calibration.n_solve + calibration.n_eval = {cal.n_solve + cal.n_eval} exceeds "
            f"capture.sessions.calib.n_frames = {sessions.calib.n_frames}"
        )
    if cal.select not in ("best", *cal.methods):
        raise ConfigError(f"calibration.select: {cal.select!r} is neither 'best' nor one of calibration.methods "
                          f"{list(cal.methods)}")
    cols, rows = cal.checkerboard.inner_corners
    if (cols + rows) % 2 == 0:
        raise ConfigError(
            f"calibration.checkerboard.inner_corners: {cols}x{rows} is symmetric under a half turn, so the "
            "corner order is ambiguous; use one odd and one even count (e.g. 8x5)"
        )
    if cfg.labels.reference_mode == "per_electrode" and cfg.labels.reference_frame is not None:
        raise ConfigError(f"labels.reference_frame: {cfg.labels.reference_frame} names one frame, but "
                          "labels.reference_mode=per_electrode picks a frame for each electrode; leave it null")
    if (cfg.labels.fiducial_views or 1) > 1 and not uses_phantom(cfg.labels):
        raise ConfigError(f"labels.fiducial_views: {cfg.labels.fiducial_views} frames' fiducials are fused by the "
                          "phantom stage, which labels use only with labels.refine.method (icp, colored) or "
                          "labels.electrodes=views (experiment=refined); the paper's labels take the reference frame's")
    _validate_rig(cfg)
    return cfg


def _validate_adapt(cfg: DictConfig) -> None:
    """The DAG's adaptations: shifted head sessions, each tested on a split of other sessions' frames."""
    ac, splits = cfg.adapt, cfg.dataset.splits
    for s, split in (ac.sessions or {}).items():
        if s not in head_sessions(cfg):
            raise ConfigError(f"adapt.sessions.{s}: not a head session of capture.sessions")
        if split not in splits or split == "train":
            raise ConfigError(f"adapt.sessions.{s}: {split!r} is not a test split of dataset.splits "
                              f"({[x for x in splits if x != 'train']})")
        if s in splits[split].sessions:
            raise ConfigError(f"adapt.sessions.{s}: split {split!r} holds {s!r} itself; the frames adapted on "
                              "would be test frames (test on another session of the domain)")
    g = cfg.grid
    grid = {f"{a}-{m}-{t}" for a in g.archs for m in g.modalities for t in g.targets}
    for r in ac.runs if ac.sessions else ():  # a grid of other runs, without adaptations: nothing to check
        if r not in grid:
            raise ConfigError(f"adapt.runs: {r!r} is not a run of the grid ({', '.join(sorted(grid))})")


def _validate_phantoms(cfg: DictConfig) -> None:
    sessions = cfg.capture.sessions
    sim = cfg.rig.sim if cfg.rig.backend == "sim" else None
    for s in head_sessions(cfg):
        p = sessions[s].phantom
        if p is not None and sim is not None and p not in sim.phantoms:
            raise ConfigError(f"capture.sessions.{s}.phantom: {p!r} is not a phantom of rig.sim.phantoms "
                              f"({sorted(sim.phantoms) or 'none'})")
        for d in sessions[s].domains or ():
            if sim is None:
                raise ConfigError(f"capture.sessions.{s}.domains: appearance shifts are the simulator's "
                                  f"(rig.backend={cfg.rig.backend} films what is there)")
            if d not in (sim.domains or {}):
                raise ConfigError(f"capture.sessions.{s}.domains: {d!r} is not a domain of rig.sim.domains "
                                  f"({sorted(sim.domains or {}) or 'none'})")
        ref = reference_session(cfg, s)
        if ref not in sessions or ref == "calib":
            raise ConfigError(f"capture.sessions.{s}.reference_session: {ref!r} is not a head session")
        if reference_session(cfg, ref) != ref:
            raise ConfigError(f"capture.sessions.{s}.reference_session: {ref!r} is itself labelled by "
                              f"{reference_session(cfg, ref)!r}'s annotation; name that session")
        if phantom_of(cfg, ref) != phantom_of(cfg, s):
            raise ConfigError(f"capture.sessions.{s}.reference_session: {ref!r} films phantom {phantom_of(cfg, ref)!r}, "
                              f"but {s!r} films {phantom_of(cfg, s)!r}: a reference annotation labels its own phantom")


def _validate_splits(cfg: DictConfig) -> None:
    splits, sessions = cfg.dataset.splits, cfg.capture.sessions
    for name in ("train", "test"):
        if name not in splits:
            raise ConfigError(f"dataset.splits: split {name!r} is missing")
    seen: dict[str, str] = {}
    for name, sp in splits.items():
        if not SESSION_NAME.match(name):
            raise ConfigError(f"dataset.splits.{name}: a split's name is lower-case letters, digits and _")
        for s in sp.sessions:
            if s not in sessions or s == "calib":
                raise ConfigError(f"dataset.splits.{name}.sessions: {s!r} is not a head session of capture.sessions")
            if s in seen:
                raise ConfigError(f"dataset.splits.{name}.sessions: {s!r} is in split {seen[s]!r} too")
            seen[s] = name
    if cfg.evaluate.split not in splits:
        raise ConfigError(f"evaluate.split: {cfg.evaluate.split!r} is not a split of dataset.splits ({list(splits)})")
    if splits.train.unseen:
        raise ConfigError("dataset.splits.train.unseen: the training split's phantoms are the seen ones")
    trained = {phantom_of(cfg, s) for s in splits.train.sessions}
    for name, sp in splits.items():
        own = {phantom_of(cfg, s) for s in sp.sessions}
        if sp.unseen and own & trained:
            raise ConfigError(f"dataset.splits.{name}.unseen: phantom(s) {sorted(own & trained)} are in the training "
                              "split too")
        if not sp.unseen and own - trained:
            raise ConfigError(f"dataset.splits.{name}.sessions: phantom(s) {sorted(own - trained)} are not in the "
                              f"training split; mark the split unseen or split it")


def _validate_rig(cfg: DictConfig) -> None:
    rig = cfg.rig
    if rig.backend == "sim":
        if rig.sim is None:
            raise ConfigError("rig.sim: no value given (the simulator's settings; rig=sim has them)")
        cam = rig.sim.camera
        if cam.min_range_mm >= cam.max_range_mm:
            raise ConfigError(f"rig.sim.camera.min_range_mm: {cam.min_range_mm} must be < max_range_mm {cam.max_range_mm}")
    if rig.backend == "ur":
        if rig.robot is None:
            raise ConfigError("rig.robot: no value given (the UR robot's host and motion caps; rig=ur_kinect has them)")
        r = rig.robot
        if r.speed_mm_s > r.max_speed_mm_s:
            raise ConfigError(f"rig.robot.speed_mm_s: {r.speed_mm_s:g} is above the cap rig.robot.max_speed_mm_s = "
                              f"{r.max_speed_mm_s:g}")
        if r.acceleration_mm_s2 > r.max_acceleration_mm_s2:
            raise ConfigError(f"rig.robot.acceleration_mm_s2: {r.acceleration_mm_s2:g} is above the cap "
                              f"rig.robot.max_acceleration_mm_s2 = {r.max_acceleration_mm_s2:g}")
        if rig.camera.device == "sim":
            raise ConfigError("rig.camera.device: a real robot needs a real camera (kinect_v2, realsense) or replay")
    if rig.backend == "replay" or rig.camera.device == "replay":
        if not rig.camera.replay_dir:
            raise ConfigError("replay_dir: the folder of the recorded sessions to replay is not set (replay_dir=/path, "
                              "in snakemake --config replay_dir=/path)")
    if cfg.capture.mode == "continuous" and rig.backend != "ur":
        raise ConfigError(f"capture.mode: continuous needs a robot that moves while the camera streams (rig.backend=ur), "
                          f"not {rig.backend!r}; use stop_and_go")




# --- keys of the command line ------------------------------------------------------------------

def schema_keys(schema: type = Config, prefix: str = "") -> list[str]:
    """Every dotted key of the schema (a session's keys as ``capture.sessions.<session>.<key>``)."""
    keys = []
    for f in dataclasses.fields(schema):
        key = f"{prefix}{f.name}"
        keys.append(key)
        inner = optional_dataclass(f.type)
        if inner is not None:
            keys += schema_keys(inner, key + ".")
        elif dict_of_dataclass(f.type) is not None:  # capture.sessions.<session>.<key>, ...
            names = BASE_SESSIONS if f.name == "sessions" else ("<name>",)
            keys += [f"{key}.{s}.{g.name}" for s in names for g in dataclasses.fields(dict_of_dataclass(f.type))]
    return keys


def _known(key: str, schema: type = Config) -> bool:
    head, _, rest = key.partition(".")
    fields = {f.name: f for f in dataclasses.fields(schema)}
    if head not in fields:
        return False
    inner = optional_dataclass(fields[head].type)
    if not rest:
        return True
    if inner is not None:
        return _known(rest, inner)
    entry = dict_of_dataclass(fields[head].type)
    if entry is not None:
        _, _, sub = rest.partition(".")
        return not sub or _known(sub, entry)
    return True  # inside a list or a free mapping: the schema's types check it


def check_overrides(overrides: list[str], groups: set[str]) -> None:
    """Refuse, before composing, an override of a key the schema does not have (one line naming it
    and the nearest valid key) and any ``+`` addition to the schema's sections: Hydra would take
    ``+labels.serch_radius_px=3`` as a new key that nothing reads."""
    args = [a for a in overrides if "=" in a and not a.startswith("-")]
    try:
        parsed = OverridesParser.create().parse_overrides(args)
    except HydraException as e:
        raise ConfigError(f"command line: {str(e).splitlines()[0]}") from None
    for o in parsed:
        key = o.key_or_group
        if key.split(".")[0].split("/")[0] == "hydra" or key in groups:
            continue
        if o.is_add() or o.is_force_add():
            raise ConfigError(f"{o.get_key_element()}: the config's sections take no new keys (a + adds one that "
                              f"nothing reads){_nearest(key)}")
        if not _known(key):
            raise ConfigError(f"{key}: no such key{_nearest(key)}")


def _nearest(key: str) -> str:
    near = difflib.get_close_matches(key, schema_keys(), n=1, cutoff=0.6)
    return f"; did you mean {near[0]}?" if near else ""
