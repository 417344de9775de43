"""The trial runner's quiescence early stop."""

import math

from cadet_ppl.experiments.trial import _still_converging


def test_creeping_error_is_not_quiescence():
    creep = [10.0 - 0.1 * k for k in range(30)]  # 0.1 mm per cycle: 2 mm over 20 cycles
    assert _still_converging(creep, 20, 0.6)
    flat = [5.0 + 0.05 * math.sin(k) for k in range(30)]  # noise only
    assert not _still_converging(flat, 20, 0.6)
    assert not _still_converging(creep[:20], 20, 0.6)  # not a full window yet
    assert not _still_converging([math.nan] * 30, 20, 0.6)
