"""corridor_safe.shields: the decentralised CBF-QP safety shield (OSQP), its cvxpy specification and
qpsolvers backends; its common path compiled (``COMPILED``: whether the extension is built).  See :mod:`.constraints` for the safe set and why it is invariant at dt = 1 s."""

from .cbf import BACKUP_STATUSES, COMPILED, STATUSES, BatchShieldResult, CBFShield, ShieldResult
from .constraints import ShieldConfig, mobile_flags

__all__ = [
    "CBFShield",
    "ShieldConfig",
    "ShieldResult",
    "BatchShieldResult",
    "STATUSES",
    "BACKUP_STATUSES",
    "mobile_flags",
    "COMPILED",
]
