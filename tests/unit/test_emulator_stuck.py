"""The rig emulator's stuck-spool injection (ehss_sim.emulator_faults, `--stuck-u`): before
faults_after_s the commanded input passes, after it the spool applies stuck_u whatever
is commanded (null and enable off included); the value is range-checked."""

from __future__ import annotations

import pytest
from ehss_sim.emulator_faults import EmulatorFaults, FaultInjector
from pydantic import ValidationError


def test_stuck_spool_ignores_commands_after_the_fault_starts() -> None:
    inj = FaultInjector(EmulatorFaults(stuck_u=10.0, faults_after_s=2.0))
    assert inj.f.any
    assert inj.stuck(-3.0, 1.9) == -3.0
    assert inj.stuck(0.0, 2.0) == 10.0
    assert inj.stuck(-10.0, 5.0) == 10.0
    assert FaultInjector(EmulatorFaults()).stuck(1.5, 100.0) == 1.5


def test_stuck_value_out_of_range_is_refused() -> None:
    with pytest.raises(ValidationError, match="stuck_u"):
        EmulatorFaults(stuck_u=11.0)
