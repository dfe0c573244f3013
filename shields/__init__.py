"""corridor_safe.shields: the decentralised CBF-QP safety shield.  Its rows, closed-form QP and checks are
the C core's (shields/core/corridor_shield.h, shipped in this package for flight software); OSQP or a
qpsolvers backend solves what the closed form declines."""

from .cbf import (
    BACKUP_STATUSES,
    INTERVENTION_THRESHOLD,
    STATUSES,
    BatchShieldResult,
    CBFShield,
    ShieldResult,
    correction,
    intervened,
)
from .constraints import ShieldConfig, mobile_flags

__all__ = [
    "CBFShield",
    "ShieldConfig",
    "ShieldResult",
    "BatchShieldResult",
    "STATUSES",
    "BACKUP_STATUSES",
    "INTERVENTION_THRESHOLD",
    "correction",
    "intervened",
    "mobile_flags",
]
