"""The watchdog sequence as a pytest test: the ``hil_session`` fixture closes the session after the
test (the safe stop), and a failed measurement fails the test with its name, value and limits.

    pytest examples/test_watchdog_pytest.py
"""

from collections.abc import Callable

import snake_hil


def test_a_cut_bus_is_seen_and_the_body_stays_on_its_path(hil_session: Callable[..., snake_hil.Session]) -> None:
    s = hil_session("scenarios/paper_n6_case2.toml", mode="lockstep", duration=4.0)
    s.step()
    s.run_until(event="mode_switch", timeout=5.0)
    s.inject("bus_blackout", duration=0.3)
    s.expect("fault_detected", fault="watchdog_expired", within=0.5)
    s.measure("max_f", s.run_for(1.0).max_f, upper=0.05, unit="m")
