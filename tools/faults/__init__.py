"""Seeded fault injection in sim time between the lockstep buses and their ends (docs/faults.md)."""

from tools.faults.fault_spec import FaultSpec, parse_fault, parse_faults
from tools.faults.inject import FaultInjector

__all__ = ["FaultInjector", "FaultSpec", "parse_fault", "parse_faults"]
