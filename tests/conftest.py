"""Shared fixtures: the plant FMU built once per session (plant_fmu.build, docs/design.md §3)
and a thin co-simulation driver around ``fmpy.fmi2.FMU2Slave`` that captures log messages."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.model_description import ModelDescription

from plant_fmu.build import build_fmu
from plant_fmu.instance import INPUTS as INPUT_NAMES
from plant_fmu.instance import OUTPUTS as OUTPUT_NAMES
from plant_fmu.instance import recording_callbacks
from plant_fmu.reference import sinusoidal_inputs

STATE_NAMES = ("x", "y", "phi", "vx", "vy", "vphi", "theta1", "theta2", "theta3", "theta4")


@pytest.fixture(scope="session")
def fmu_path() -> Path:
    """The up-to-date plant FMU (compiled on first use, then taken from the cache)."""
    return build_fmu()


@dataclass(frozen=True)
class FmuInfo:
    path: Path
    unzip_dir: str
    md: ModelDescription
    vr: dict[str, int]


@pytest.fixture(scope="session")
def fmu_info(fmu_path: Path, tmp_path_factory: pytest.TempPathFactory) -> FmuInfo:
    """The FMU extracted once, with its model description and a name -> value reference map."""
    unzip_dir = extract(str(fmu_path), str(tmp_path_factory.mktemp("fmu")))
    md = read_model_description(str(fmu_path))
    return FmuInfo(fmu_path, unzip_dir, md, {v.name: v.valueReference for v in md.modelVariables})


class Plant:
    """One FMU instance (CS or ME) with a Python logger that records every message."""

    STATE_NAMES = STATE_NAMES
    INPUT_NAMES = INPUT_NAMES
    OUTPUT_NAMES = OUTPUT_NAMES

    def __init__(self, info: FmuInfo, name: str, kind: str = "cs", logging_on: bool = False):
        self.info = info
        self.messages: list[tuple[int, str, str]] = []

        # keep the ctypes callbacks alive as long as the instance
        self.callbacks = recording_callbacks(self.messages)
        cls = FMU2Slave if kind == "cs" else FMU2Model
        self.fmu = cls(guid=info.md.guid, unzipDirectory=info.unzip_dir,
                       modelIdentifier="MWMR", instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=logging_on)
        self.time = 0.0
        self.freed = False

    def vrs(self, names: Sequence[str]) -> list[int]:
        return [self.info.vr[n] for n in names]

    def initialize(self, params: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        """setupExperiment, enter init, set parameters (model_variant as Integer), exit init."""
        params = dict(params or {})
        self.fmu.setupExperiment(startTime=start_time)
        self.time = start_time
        self.fmu.enterInitializationMode()
        if "model_variant" in params:
            self.fmu.setInteger(self.vrs(["model_variant"]), [int(params.pop("model_variant"))])
        if params:
            self.fmu.setReal(self.vrs(list(params)), [float(v) for v in params.values()])
        self.fmu.exitInitializationMode()

    def get(self, names: Sequence[str] = STATE_NAMES) -> np.ndarray:
        return np.array(self.fmu.getReal(self.vrs(names)))

    def step(self, u: Sequence[float], h: float) -> None:
        """Set the seven inputs (tau1..tau4, fx, fy, fw) and advance one communication step."""
        self.fmu.setReal(self.vrs(INPUT_NAMES), [float(x) for x in u])
        self.fmu.doStep(self.time, h)
        self.time += h

    def run(self, u: np.ndarray, h: float, names: Sequence[str] = STATE_NAMES) -> np.ndarray:
        """Step through the rows of u (N, 7); returns the outputs at the N+1 points."""
        out = [self.get(names)]
        for row in u:
            self.step(row, h)
            out.append(self.get(names))
        return np.array(out)

    def restore(self, blob: bytes, time: float) -> None:
        """Set the FMU state serialized in ``blob`` (taken at ``time``) into this instance."""
        state = self.fmu.deSerializeFMUstate(blob)
        self.fmu.setFMUstate(state)
        self.fmu.freeFMUstate(state)
        self.time = time

    def errors(self) -> list[str]:
        return [m for status, _cat, m in self.messages if status >= 3]

    def free(self) -> None:
        if not self.freed:
            self.fmu.freeInstance()
            self.freed = True


@pytest.fixture
def make_plant(fmu_info: FmuInfo) -> Iterator[Callable[..., Plant]]:
    """Factory of Plant instances; every instance is freed at teardown."""
    plants: list[Plant] = []

    def make(name: str = "plant", kind: str = "cs", logging_on: bool = False) -> Plant:
        p = Plant(fmu_info, name, kind, logging_on)
        plants.append(p)
        return p

    yield make
    for p in plants:
        p.free()


@pytest.fixture(scope="session")
def excitation() -> Callable[..., np.ndarray]:
    """``excitation(n, h, seed=0)`` -> (n, 7) inputs: torques within 2 N m, disturbances."""
    return sinusoidal_inputs


@pytest.fixture(scope="session")
def paper_comparison_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``mwmr compare`` of all six controllers on the paper's lemniscate, run once."""
    from mwmr.compare import compare
    from scenarios.loader import load_scenario, scenario_path

    out = tmp_path_factory.mktemp("compare")
    compare(load_scenario(scenario_path("lemniscate")), out, progress=False, workers=2)
    return out


@pytest.fixture(scope="session")
def paper_comparison(paper_comparison_dir: Path) -> dict:
    """Controller name -> metrics of the paper comparison (its summary.json)."""
    import json

    return json.loads((paper_comparison_dir / "summary.json").read_text())["controllers"]


@pytest.fixture(scope="session")
def paper_comparison_logs(paper_comparison_dir: Path, paper_comparison: dict) -> dict:
    """Controller name -> log DataFrame of the paper comparison."""
    import pandas as pd

    return {n: pd.read_csv(paper_comparison_dir / n / "log.csv") for n in paper_comparison}
