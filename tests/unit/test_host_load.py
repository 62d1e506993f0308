"""The machine's CPU shares (bridge/runs/host_load.py): what a run's report says about its host."""
import os

import pytest

from bridge.runs.host_load import cpu_ticks, shares_pct


def test_the_shares_split_the_time_between_two_readings():
    # user nice system idle iowait irq softirq steal
    before = (100, 0, 50, 1000, 5, 0, 1, 40)
    after = (130, 0, 60, 1050, 5, 0, 1, 50)  # 40 busy (user + system), 50 idle, 10 steal of 100
    assert shares_pct(before, after) == {"cores": os.cpu_count(), "busy_pct": 40.0, "idle_pct": 50.0,
                                         "steal_pct": 10.0}


def test_iowait_counts_as_idle_and_interrupts_as_busy():
    s = shares_pct((0,) * 8, (0, 0, 0, 10, 10, 5, 5, 0))
    assert (s["busy_pct"], s["idle_pct"], s["steal_pct"]) == (33.3, 66.7, 0.0)


@pytest.mark.parametrize("before, after", [(None, (1,) * 8), ((1,) * 8, None), ((1,) * 8, (1,) * 8)])
def test_no_shares_without_two_readings_with_time_between(before, after):
    assert shares_pct(before, after) is None


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="no /proc/stat on this system")
def test_the_machine_counters_read_from_proc_stat_only_grow():
    a = cpu_ticks()
    sum(i * i for i in range(200_000))  # some CPU time in between
    b = cpu_ticks()
    assert a is not None and len(a) == len(b) == 8
    assert all(y >= x for x, y in zip(a, b)) and sum(b) > sum(a)
