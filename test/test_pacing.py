"""The simulated driver's pacing, and how a reader tells its backlog drops from transport loss."""
from __future__ import annotations

import pytest

from rpm_sim.pacing import MAX_BACKLOG_S, MAX_CATCH_UP, Delivery, Pacer

pytestmark = pytest.mark.unit

H = 0.002
T0 = 1_000_000_000


def _run(wall: list[float]) -> tuple[Pacer, list[int]]:
    """Step a pacer at the given wall-clock callback times; the stamps it published."""
    p = Pacer(H, now=0.0)
    stamps = []
    for now in wall:
        steps, _ = p.due(now)
        stamps += [p.next_stamp_ns(T0) for _ in range(steps)]
    return p, stamps


def test_late_callbacks_catch_up_and_a_long_stall_drops_the_backlog() -> None:
    # on time for 1 s, one callback 0.08 s late, then a 1.2 s stall, then on time again
    wall = [k * H for k in range(1, 501)] + [1.08] + [1.08 + k * H for k in range(1, 100)]
    wall += [2.4 + k * H for k in range(500)]
    p, stamps = _run(wall)
    steps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert min(steps) == max(steps[:540]) == round(H * 1e9)     # the late callback caught up
    assert p.backlog_resets == 1 and p.skipped > 0
    big = [s for s in steps if s > MAX_BACKLOG_S * 1e9]
    assert len(big) == 1 and big[0] == (p.skipped + 1) * round(H * 1e9)
    # never more than MAX_CATCH_UP in one callback
    assert Pacer(H, now=0.0).due(0.3)[0] == MAX_CATCH_UP


def test_delivery_counts_the_drivers_drop_apart_from_transport_loss() -> None:
    wall = [k * H for k in range(1, 501)] + [1.9 + k * H for k in range(500)]
    p, stamps = _run(wall)
    d = Delivery.of(stamps, H)
    assert d.backlog_drops == 1 and d.backlog_missing == p.skipped
    assert d.published == len(stamps) and d.delivered == 1.0
    # a reader that lost 10 samples in one burst and 5 scattered ones
    lost = set(range(300, 310)) | {50, 120, 700, 800, 900}
    got = [s for i, s in enumerate(stamps) if i not in lost]
    d = Delivery.of(got, H)
    assert d.backlog_missing == p.skipped
    assert d.delivered == pytest.approx((len(stamps) - 15) / len(stamps), abs=1e-12)
    # incremental equals batch; duplicates and older stamps do not extend the span
    inc = Delivery(H)
    for s in got:
        inc.add(s)
    inc.add(got[5])
    assert inc.published == d.published and inc.backlog_missing == d.backlog_missing
    assert Delivery(H).delivered is None
