"""fmu_common.slavebase and the slaves built on it: staging, refusal of broken resources,
torque overflow, FMU state round trips, and interfaces identical to the recorded ones."""

from __future__ import annotations

import pytest

from cosim.build.pythonfmus import COMMON_DIR, CONTROLLER_DIR, PLANT_DIR, BuildError, _stage

# --------------------------------------------------------------------------- staging


def test_stage_refuses_two_runtime_modules_with_one_basename(tmp_path):
    with pytest.raises(BuildError, match="distinct basenames") as e:
        _stage(tmp_path / "a", PLANT_DIR / "slave.py", "x_slave", "x_rt",
               [PLANT_DIR / "model.py", PLANT_DIR / "interface.py", CONTROLLER_DIR / "interface.py"])
    assert "plant_fmu/interface.py" in str(e.value) and "controller_fmu/interface.py" in str(e.value)
    with pytest.raises(BuildError, match="__init__"):
        _stage(tmp_path / "b", PLANT_DIR / "slave.py", "x_slave", "x_rt", [COMMON_DIR / "__init__.py"])
    script = _stage(tmp_path / "c", PLANT_DIR / "slave.py", "x_slave", "x_rt", [PLANT_DIR / "model.py"])
    assert script.name == "x_slave.py" and (tmp_path / "c" / "x_rt" / "model.py").is_file()
