"""Drake log notices that say nothing about this project's simulations, filtered out of the "drake" logger.

`quiet_half_space_notice()` drops the notice Drake logs for every new context of a plant with a rigid
half-space (the lift trial's table): that a half-space takes no part in deformable contact. No dexdrake
plant has deformable bodies. Every other Drake message passes.
"""

from __future__ import annotations

import logging

_HALF_SPACE_NOTICE = "half spaces are not currently supported for deformable contact"


class _HalfSpaceDeformableNotice(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return _HALF_SPACE_NOTICE not in record.getMessage()


def quiet_half_space_notice() -> None:
    """Install the filter on the "drake" logger (once per process)."""
    logger = logging.getLogger("drake")
    if not any(isinstance(existing, _HalfSpaceDeformableNotice) for existing in logger.filters):
        logger.addFilter(_HalfSpaceDeformableNotice())
