"""Comparison suites: scenarios x controllers, validated from a TOML file.

A suite names its controllers (``[controllers.NAME]``: the ``type``, the normal it assumes and
its ``[controller]`` gains, with per-scenario replacements under ``on``) and its scenarios
(``[[scenarios]]``: a shipped name or a path, dotted-field overrides under ``set``, the plant and
its friction). Every cell runs in sampled data at the suite's ``rate_hz``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, PositiveInt, ValidationError, model_validator

from ..errors import ScenarioError, did_you_mean
from ..scenarios import loader
from ..scenarios.schema import Strict

_SHIPPED = resources.files("adaptive_contact") / "suites"

KINDS = ("adaptive", "frozen", "hybrid", "parallel", "impedance")
#: The version of a cell's files; part of every cell's id.
FORMAT = 1
#: Keys the suite sets itself, refused in a scenario's ``set`` and in a controller's gains.
SUITE_SET = ("simulation.mode", "simulation.rate_hz", "controller.type", "controller.assumed_normal")


class ControllerSpec(Strict):
    """One controller of a suite: ``type`` and ``assumed_normal`` as in [controller], ``gains``
    (any other [controller] keys) for every scenario, and ``on.SCENARIO`` tables that replace
    ``gains`` for that scenario (an empty table keeps the scenario's own gains)."""

    label: str | None = None
    type: Literal[KINDS] = "adaptive"  # type: ignore[valid-type]
    assumed_normal: Literal["estimate", "true"] = "estimate"
    gains: dict[str, Any] = {}
    on: dict[str, dict[str, Any]] = {}


class ScenarioSpec(Strict):
    """One scenario of a suite: ``scenario`` (shipped name or path), ``set`` (dotted field ->
    value), ``plant`` (``analytic`` or ``mujoco``) and the MuJoCo plant's ``friction``."""

    name: Annotated[str, Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.-]+$")]
    scenario: str
    description: str = ""
    set: dict[str, Any] = {}
    plant: Literal["analytic", "mujoco"] = "analytic"
    friction: Annotated[float, Field(ge=0, le=10)] = 0.0

    @model_validator(mode="after")
    def _friction(self):
        if self.friction and self.plant != "mujoco":
            raise ValueError(
                f"scenario {self.name!r}: friction is a property of the MuJoCo plant; set plant = 'mujoco'"
            )
        return self


class SuiteSpec(Strict):
    """The file: ``rate_hz`` and ``duration`` (s, default each scenario's) of every cell,
    ``stride`` (every k-th sample kept for the figures), the controllers and the scenarios."""

    name: str | None = None
    description: str = ""
    rate_hz: Annotated[float, Field(gt=0, le=1e5)] = 1000.0
    duration: Annotated[float, Field(gt=0, le=600)] | None = None
    stride: Annotated[PositiveInt, Field(le=10_000)] = 10
    controllers: Annotated[dict[str, ControllerSpec], Field(min_length=1, max_length=50)]
    scenarios: Annotated[list[ScenarioSpec], Field(min_length=1, max_length=200)]

    @model_validator(mode="after")
    def _names(self):
        names = [s.name for s in self.scenarios]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"scenario names must differ; {dup[0]!r} is used twice")
        for cname, c in self.controllers.items():
            for s in c.on:
                if s not in names:
                    raise ValueError(
                        f"controller {cname!r}: 'on' names scenario {s!r}, which the suite does not "
                        f"have{did_you_mean(s, names)}"
                    )
        return self


@dataclass(frozen=True)
class Cell:
    """One (scenario, controller) run: its validated raw scenario, plant and id."""

    scenario: str
    controller: str
    label: str
    raw: dict
    plant: str
    friction: float
    rate_hz: float
    stride: int

    @property
    def cell_id(self) -> str:
        key = {
            "format": FORMAT,
            "raw": self.raw,
            "plant": self.plant,
            "friction": self.friction,
            "rate_hz": self.rate_hz,
            "stride": self.stride,
        }
        text = json.dumps(key, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Suite:
    spec: SuiteSpec
    label: str
    cells: tuple[Cell, ...]

    @property
    def name(self) -> str:
        return self.spec.name or Path(self.label).stem

    @property
    def controllers(self) -> list[str]:
        return list(self.spec.controllers)

    @property
    def scenarios(self) -> list[ScenarioSpec]:
        return list(self.spec.scenarios)

    def label_of(self, controller: str) -> str:
        return self.spec.controllers[controller].label or controller


def shipped_suites() -> dict[str, str]:
    return loader.shipped_files(_SHIPPED)


def load_suite(name_or_path: str | Path) -> Suite:
    """Load and validate a suite (shipped name, e.g. "standard", or path); every cell's scenario
    is validated and built here, so that a bad cell is refused before anything runs."""
    text, label, here = loader.read_named(name_or_path, "suite", _SHIPPED)
    raw = loader.parse_toml(text, f"suite {label}")
    return suite_from_dict(raw, label, here)


def suite_from_dict(raw: dict, label: str = "<suite>", here: Path | None = None) -> Suite:
    from ..scenarios import build

    try:
        spec = SuiteSpec.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(f"{_describe(exc.errors()[0])} (suite {label})") from None
    cells = []
    for s in spec.scenarios:
        try:
            base, _ = loader.resolve(loader.scenario_ref(s.scenario, here))
        except ScenarioError as exc:
            raise ScenarioError(f"{exc} (scenario {s.name!r} of suite {label})") from None
        owned = SUITE_SET + (("simulation.duration",) if spec.duration is not None else ())
        for key in s.set:
            if key in owned or key.startswith("controller."):
                raise ScenarioError(
                    f"scenario {s.name!r} sets {key!r}, which the suite sets for every cell "
                    f"({_where_set(key)}) (suite {label})"
                )
        fixed = {**s.set, "simulation.mode": "sampled", "simulation.rate_hz": spec.rate_hz}
        if spec.duration is not None:
            fixed["simulation.duration"] = spec.duration
        for cname, c in spec.controllers.items():
            gains = c.on.get(s.name, c.gains)
            for key in gains:
                if key in ("type", "assumed_normal") or "." in key:
                    raise ScenarioError(
                        f"controller {cname!r}: {key!r} is not a gain; "
                        + (
                            "set it beside 'gains' in the controller's table"
                            if "." not in key
                            else "give [controller] keys"
                        )
                        + f" (suite {label})"
                    )
            over = dict(fixed)
            over.update({f"controller.{k}": v for k, v in gains.items()})
            over["controller.type"], over["controller.assumed_normal"] = c.type, c.assumed_normal
            where = f"controller {cname!r} on scenario {s.name!r} of suite {label}"
            cell_raw = base
            for key, value in over.items():
                loader.check_field(key, where)
                try:
                    cell_raw = loader.set_field(cell_raw, key, value)
                except (KeyError, IndexError, ValueError, TypeError) as exc:
                    raise ScenarioError(f"cannot set {key!r} ({where}): {exc}") from None
            try:  # a bad cell is refused before anything runs
                build(loader.validate(cell_raw, where))
            except ScenarioError as exc:
                raise ScenarioError(f"{exc} ({where})") from None
            shown = c.label or cname
            cells.append(Cell(s.name, cname, shown, cell_raw, s.plant, s.friction, spec.rate_hz, spec.stride))
    return Suite(spec, label, tuple(cells))


def _where_set(key: str) -> str:
    if key.startswith("controller."):
        return "a controller's table or its gains"
    return {"simulation.rate_hz": "the suite's rate_hz", "simulation.duration": "the suite's duration"}.get(
        key, "sampled data, always"
    )


def _describe(err: dict) -> str:
    loc = [str(p) for p in err["loc"]]
    kind = err["type"]
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "extra_forbidden":
        *path, key = loc
        model, where = SuiteSpec, "the top level"
        if path[:1] == ["controllers"] and len(path) == 2:
            model, where = ControllerSpec, f"[controllers.{path[1]}]"
        elif path[:1] == ["scenarios"] and len(path) == 2:
            model, where = ScenarioSpec, f"[[scenarios]] #{int(path[1]) + 1}"
        names = list(model.model_fields)
        return f"unknown key {key!r} in {where}{did_you_mean(key, names)}; allowed: {', '.join(names)}"
    where = ".".join(loc) or "top level"
    if kind == "missing":
        return f"missing key {where!r}"
    if kind == "value_error":
        return msg
    return f"{where}: {msg}, got {err.get('input')!r}"
