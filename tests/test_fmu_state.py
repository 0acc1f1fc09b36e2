"""FMU state get/set/serialize (roll-back for a master) and instance independence
(docs/design.md §3)."""

from __future__ import annotations

from ctypes import c_double

import numpy as np
import pytest

T = 0.1


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


@pytest.fixture
def u(excitation) -> np.ndarray:
    return excitation(60, T, seed=3)


def test_roll_back_and_rerun_is_bit_identical(make_plant, u) -> None:
    plant = make_plant()
    plant.initialize({"vx0": 0.2, "vphi0": -0.4})
    plant.run(u[:10], T)
    saved_time = plant.time
    state = plant.fmu.getFMUstate()
    first = plant.run(u[10:40], T, plant.OUTPUT_NAMES)
    plant.fmu.setFMUstate(state)
    plant.time = saved_time
    second = plant.run(u[10:40], T, plant.OUTPUT_NAMES)
    assert _bits(first) == _bits(second)
    # the restored state carries its time: stepping from the later time is now refused
    plant.fmu.setFMUstate(state)
    with pytest.raises(Exception, match="fmi2DoStep"):
        plant.fmu.doStep(saved_time + 30 * T, T)
    plant.fmu.freeFMUstate(state)


def test_serialized_state_restores_bit_identically(make_plant, u) -> None:
    plant = make_plant()
    plant.initialize({"m": 25.0, "vy0": 0.3})
    plant.run(u[:15], T)
    t15 = plant.time
    state = plant.fmu.getFMUstate()
    blob = plant.fmu.serializeFMUstate(state)
    assert blob == plant.fmu.serializeFMUstate(state)          # deterministic bytes
    plant.fmu.freeFMUstate(state)
    first = plant.run(u[15:], T, plant.OUTPUT_NAMES)

    # restore into the same instance ...
    restored = plant.fmu.deSerializeFMUstate(blob)
    plant.fmu.setFMUstate(restored)
    plant.time = t15
    again = plant.run(u[15:], T, plant.OUTPUT_NAMES)
    assert _bits(first) == _bits(again)
    assert plant.fmu.serializeFMUstate(restored) == blob
    plant.fmu.freeFMUstate(restored)

    # ... and into a fresh instance (parameters travel with the state)
    other = make_plant("other")
    other.initialize()
    other.restore(blob, t15)
    assert other.fmu.getReal([other.info.vr["m"]]) == [25.0]
    assert _bits(other.run(u[15:], T, other.OUTPUT_NAMES)) == _bits(first)


def test_restored_integrator_step_is_checked(make_plant) -> None:
    """The adaptive integrator's next step size travels with the state (the last 8 bytes);
    one outside [0, h_max] is refused."""
    import struct

    plant = make_plant()
    plant.initialize({"vx0": 0.3})
    plant.run(np.zeros((3, 7)), T)
    state = plant.fmu.getFMUstate()
    blob = bytearray(plant.fmu.serializeFMUstate(state))
    plant.fmu.freeFMUstate(state)
    assert 0.0 < struct.unpack_from("d", blob, len(blob) - 8)[0] <= 0.1  # h_max
    for bad in (-1e-3, 0.2, float("nan")):
        struct.pack_into("d", blob, len(blob) - 8, bad)
        with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
            plant.fmu.deSerializeFMUstate(bytes(blob))
        assert "the state's integrator step" in plant.errors()[-1]


def test_two_instances_do_not_affect_each_other(make_plant, u) -> None:
    cfg_a = {"vx0": 0.1}
    cfg_b = {"m": 35.0, "model_variant": 1, "vphi0": 0.7, "h_max": 5e-4}
    alone = {}
    for key, cfg in (("a", cfg_a), ("b", cfg_b)):
        p = make_plant(f"alone-{key}")
        p.initialize(dict(cfg))
        alone[key] = p.run(u, T, p.OUTPUT_NAMES)
        p.free()

    a, b = make_plant("a"), make_plant("b")
    a.initialize(dict(cfg_a))
    b.initialize(dict(cfg_b))
    out_a, out_b = [a.get(a.OUTPUT_NAMES)], [b.get(b.OUTPUT_NAMES)]
    for k, row in enumerate(u):
        a.step(row, T)
        b.step(-row if k == 30 else row, T)  # b deviates once; a must not notice
        out_a.append(a.get(a.OUTPUT_NAMES))
        out_b.append(b.get(b.OUTPUT_NAMES))
    assert _bits(np.array(out_a)) == _bits(alone["a"])
    assert _bits(np.array(out_b[:31])) == _bits(alone["b"][:31])
    assert _bits(np.array(out_b[31:])) != _bits(alone["b"][31:])
    # freeing one leaves the other working
    b.free()
    a.step(u[0], T)
    assert np.all(np.isfinite(a.get()))


def test_model_exchange_state_round_trip(make_plant) -> None:
    plant = make_plant(kind="me")
    plant.initialize({"vx0": 0.4})
    plant.fmu.enterContinuousTimeMode()
    nx = 10
    x = (c_double * nx)()
    plant.fmu.getContinuousStates(x, nx)
    saved = np.array(x)
    state = plant.fmu.getFMUstate()
    blob = plant.fmu.serializeFMUstate(state)
    x[:] = np.arange(nx, dtype=float)
    plant.fmu.setContinuousStates(x, nx)
    plant.fmu.setTime(3.0)
    plant.fmu.deSerializeFMUstate(blob, state)   # re-uses the allocated state
    plant.fmu.setFMUstate(state)
    plant.fmu.freeFMUstate(state)
    plant.fmu.getContinuousStates(x, nx)
    assert _bits(np.array(x)) == _bits(saved)
    # a Model Exchange state cannot be loaded into a Co-Simulation instance
    cs = make_plant("cs")
    cs.initialize()
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        cs.fmu.deSerializeFMUstate(blob)
    assert "Model Exchange instance" in cs.errors()[-1]


@pytest.mark.parametrize(("name", "value", "message"), [
    ("m", -1.0, "the state's parameters are invalid: mass m = -1 kg must be positive"),
    ("Jz", float("nan"), "the state's parameters are invalid: yaw inertia Jz = nan"),
    ("h_max", 0.0, "the state's parameters are invalid: h_max = 0 s must be positive"),
    ("x", float("inf"), "the state's x is not finite"),
])
def test_restored_state_goes_through_the_initialization_checks(make_plant, fmu_info, name,
                                                               value, message) -> None:
    """A serialized state with invalid contents (edited bytes: a master cannot produce it
    otherwise) is refused with a message, and the instance keeps its own state."""
    import struct

    plant = make_plant()
    plant.initialize({"vx0": 0.3})
    state = plant.fmu.getFMUstate()
    blob = bytearray(plant.fmu.serializeFMUstate(state))
    header = 4 + 4 + 4 + 4 + 8          # magic, version, type, mode, time
    offset = header + 8 * fmu_info.vr[name]
    assert struct.unpack_from("d", blob, offset)[0] == plant.get([name])[0]  # the layout
    struct.pack_into("d", blob, offset, value)
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        plant.fmu.deSerializeFMUstate(bytes(blob))
    assert message in plant.errors()[-1]
    plant.fmu.freeFMUstate(state)
    assert plant.get(["vx"])[0] == 0.3
