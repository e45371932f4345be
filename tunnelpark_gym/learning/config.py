"""Run settings of the command-line programs: their shared options, and settings from a TOML
file (``--config run.toml``) with flags as overrides.

* :func:`add_expert_arguments` (the expert's options, defined once), :func:`add_fit_arguments`
  (the supervised fit and the network), :func:`fit_settings` and :func:`expert_config`.
* :func:`add_config_argument` and :func:`parse_args`: ``--config FILE`` gives any option's
  value under its long name (``plan-margins = [0.5, 0.4]``; dashes or underscores), at the top
  level or in a table named after the option's group (``[expert]``, ``[fit]``, ...); the
  command line overrides the file; an unknown key, a value of the wrong type or a choice not
  offered is a ``ValueError`` naming the file and the key. Options the file sets are no longer
  required on the command line.
* :func:`write_settings`: the resolved settings as TOML (``settings.toml`` next to a run's
  results; ``--config`` reads it back).

TOML is read with :mod:`tomllib` (Python 3.11+) or ``tomli`` (3.10).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .bc import BCConfig
from .model import PolicySpec

__all__ = [
    "add_config_argument",
    "parse_args",
    "load_toml",
    "write_settings",
    "settings_toml",
    "add_expert_arguments",
    "expert_config",
    "add_fit_arguments",
    "fit_settings",
]

#: option destinations never written to (nor read from) a settings file
_NOT_SETTINGS = ("config", "help", "resume")


def load_toml(path: str | os.PathLike) -> dict[str, Any]:
    """The TOML file ``path`` as a dict; ``ValueError`` naming the file when it is not TOML."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"config file {str(p)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {str(p)!r} is not valid TOML: {exc}") from None


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    """``--config FILE``: settings from a TOML file (see the module doc)."""
    parser.add_argument(
        "--config", metavar="FILE",
        help="settings from a TOML file (keys: the long option names; flags override it)",
    )  # fmt: skip


def _actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {
        a.dest: a
        for a in parser._actions
        if a.option_strings and a.dest not in _NOT_SETTINGS and a.dest is not argparse.SUPPRESS
    }


def _groups(parser: argparse.ArgumentParser) -> dict[str, set[str]]:
    out = {}
    for g in parser._action_groups:
        if g.title in ("options", "optional arguments", "positional arguments") or not g.title:
            continue
        out[g.title] = {a.dest for a in g._group_actions}
    return out


def _convert(where: str, action: argparse.Action, value: Any) -> Any:
    """``value`` of the TOML file as the option ``action`` would have parsed it."""
    kind = action.type
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    many = action.nargs in ("+", "*") or isinstance(action.nargs, int)
    items = value if isinstance(value, list) else [value]
    if not many and isinstance(value, list):
        raise ValueError(f"{where} takes one value, got a list {value!r}")
    if action.nargs == "+" and not items:
        raise ValueError(f"{where} needs at least one value")
    conv = []
    for v in items:
        if kind is int:
            ok = isinstance(v, int) and not isinstance(v, bool)
            want = "an integer"
        elif kind is float:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            want = "a number"
        else:
            ok = isinstance(v, str)
            want = "a string"
        if not ok:
            raise ValueError(f"{where} must be {want}, got {v!r}")
        v = kind(v) if callable(kind) else v
        if action.choices is not None and v not in action.choices:
            raise ValueError(f"{where} must be one of {list(action.choices)}, got {v!r}")
        conv.append(v)
    return conv if many else conv[0]


def _from_file(parser: argparse.ArgumentParser, path: str) -> dict[str, Any]:
    """The option values of the TOML file ``path`` by destination (module doc)."""
    data = load_toml(path)
    actions, groups = _actions(parser), _groups(parser)
    flat: dict[str, tuple[str, Any]] = {}

    def put(key: str, value: Any, table: str | None) -> None:
        dest = key.replace("-", "_")
        where = f"{path}: {table + '.' if table else ''}{key}"
        if dest not in actions or (table is not None and dest not in groups[table]):
            valid = sorted(a.replace("_", "-") for a in actions)
            raise ValueError(f"{where}: unknown setting {key!r}; valid keys: {', '.join(valid)}")
        if dest in flat:
            raise ValueError(f"{where}: {key!r} is set twice")
        flat[dest] = (where, value)

    for key, value in data.items():
        if isinstance(value, dict):
            if key not in groups:
                raise ValueError(
                    f"{path}: unknown table [{key}]; tables: {', '.join(sorted(groups)) or 'none'}"
                )
            for k, v in value.items():
                put(k, v, key)
        else:
            put(key, value, None)
    return {dest: _convert(where, actions[dest], v) for dest, (where, v) in flat.items()}


def parse_args(
    parser: argparse.ArgumentParser, argv: Sequence[str] | None = None, base: str | None = None
) -> argparse.Namespace:
    """``parser.parse_args(argv)`` with the settings of ``--config FILE`` (and, under them,
    of the file ``base``, e.g. a run's own ``settings.toml`` when it is resumed) as defaults.
    Raises ``ValueError`` for a bad file (the caller prints it)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config")
    known, _ = pre.parse_known_args(argv)
    values: dict[str, Any] = {}
    for path in (base, known.config):
        if path:
            values.update(_from_file(parser, path))
    if values:
        actions = _actions(parser)
        for dest in values:
            actions[dest].required = False
        parser.set_defaults(**values)
    args = parser.parse_args(argv)
    args.settings_from = [p for p in (base, known.config) if p]
    return args


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if isinstance(v, int) or math.isfinite(v) else f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def settings_toml(parser: argparse.ArgumentParser, args: argparse.Namespace, note: str = "") -> str:
    """The resolved option values of ``args`` as TOML (unset options left out)."""
    lines = [f"# {line}" for line in note.splitlines()] if note else []
    for dest in _actions(parser):
        value = getattr(args, dest, None)
        if value is None:
            continue
        lines.append(f"{dest.replace('_', '-')} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def write_settings(
    path: str | os.PathLike, parser: argparse.ArgumentParser, args: argparse.Namespace,
    note: str = "",
) -> Path:  # fmt: skip
    """Write :func:`settings_toml` to ``path``; returns it."""
    p = Path(path)
    p.write_text(settings_toml(parser, args, note))
    return p


def add_expert_arguments(
    parser, whose: str, plan_margins: Sequence[float] | None = None, speed_cap: float | None = None
) -> None:
    """``--plan-margins``, ``--speed-cap`` and ``--coarse-margins`` (group ``expert``): the
    :class:`~tunnelpark_gym.expert.ExpertConfig` fields of ``whose`` expert ("the expert's",
    "the labelling expert's"), with these defaults (None: the option is unset)."""
    parser = parser.add_argument_group("expert")
    parser.add_argument(
        "--plan-margins", type=float, nargs="+", metavar="M",
        default=None if plan_margins is None else list(plan_margins),
        help=f"extra clearance (m) of {whose} first plan, tried in turn until one succeeds "
        "(ExpertConfig.plan_margins; default 0: the paper's tunnels)",
    )  # fmt: skip
    parser.add_argument(
        "--speed-cap", type=float, default=speed_cap, metavar="V",
        help=f"{whose} plans' speed limit in m/s (ExpertConfig.speed_cap; default 0: the car's "
        "v_max)",
    )  # fmt: skip
    parser.add_argument(
        "--coarse-margins", action="store_true",
        help=f"the hybrid A* search of {whose} plan grows the car by the plan margin too "
        "(ExpertConfig.coarse_margins: the plans then keep margins the 5 cm search path cannot)",
    )  # fmt: skip


def add_fit_arguments(parser) -> None:
    """The options of the supervised fit (:class:`BCConfig` less epochs and seed) and of the
    network (:class:`PolicySpec`), shared by ``train_bc`` and ``train_dagger`` (option
    groups ``fit`` and ``network``)."""
    d, s = BCConfig(), PolicySpec()
    net = parser.add_argument_group("network")
    parser = parser.add_argument_group("fit")
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--weight-decay", type=float, default=d.weight_decay)
    parser.add_argument("--val-fraction", type=float, default=d.val_fraction)
    parser.add_argument("--loss", choices=("nll", "mse"), default=d.loss)
    net.add_argument("--net-arch", type=int, nargs="+", default=list(s.net_arch))
    net.add_argument("--activation", choices=("relu", "tanh"), default=s.activation)
    net.add_argument("--log-std-init", type=float, default=s.log_std_init)
    net.add_argument(
        "--goal-zoom", type=float, default=s.goal_zoom, metavar="M",
        help="> 0: the network also reads tanh(goal offset / M metres), a magnified view of the "
        "last metre (tunnelpark_gym.learning.features.GoalZoom); with train_dagger --init-model of a "
        "model without it, the model is widened with zero weights on the new inputs (0: off)",
    )  # fmt: skip
    net.add_argument(
        "--lidar-conv", type=int, nargs="*", default=list(s.lidar_conv), metavar="C",
        help="channels of circular convolutions over the lidar ring (e.g. 16 32 32; each after "
        "the first halves the rays; tunnelpark_gym.learning.features.RingLidar); none (the "
        "default): the rays are flat MLP inputs",
    )  # fmt: skip
    net.add_argument(
        "--lidar-kernel", type=int, default=s.lidar_kernel, metavar="K",
        help="width of those convolutions in rays (odd)",
    )
    parser.add_argument(
        "--no-mirror", action="store_true",
        help="do not add the left-right mirror image of every training state",
    )  # fmt: skip
    parser.add_argument(
        "--threads", type=int, default=0, help="torch threads for training (0: torch's default)"
    )


def fit_settings(args, **bc_fields) -> tuple[BCConfig, PolicySpec]:
    """``(BCConfig, PolicySpec)`` from the options of :func:`add_fit_arguments`; ``bc_fields``
    adds the rest (e.g. ``epochs``, ``seed``). Raises ValueError naming a bad value."""
    config = BCConfig(
        batch_size=args.batch_size,
        lr=args.lr,
        weight_decay=args.weight_decay,
        val_fraction=args.val_fraction,
        loss=args.loss,
        mirror=not args.no_mirror,
        **bc_fields,
    )
    spec = PolicySpec(
        tuple(args.net_arch), args.activation, args.log_std_init, args.goal_zoom,
        tuple(args.lidar_conv), args.lidar_kernel,
    )  # fmt: skip
    return config, spec


def expert_config(args):
    """The :class:`~tunnelpark_gym.expert.ExpertConfig` of the options of
    :func:`add_expert_arguments` that are set (None when none is: the expert's defaults)."""
    given = {}
    if args.plan_margins is not None:
        given["plan_margins"] = tuple(args.plan_margins)
    if args.speed_cap is not None:
        given["speed_cap"] = args.speed_cap
    if args.coarse_margins:
        given["coarse_margins"] = True
    if not given:
        return None
    from tunnelpark_gym.expert import ExpertConfig

    return ExpertConfig(**given)
