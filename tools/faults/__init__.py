"""Seeded fault injection in sim time between the lockstep buses and their ends (docs/faults.md)."""

from tools.faults.inject import FaultInjector
from tools.faults.spec import FaultSpec, parse_fault, parse_faults

__all__ = ["FaultInjector", "FaultSpec", "parse_fault", "parse_faults"]
