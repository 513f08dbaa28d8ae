"""The dashboard in a real headless Chromium, served by a real server on 127.0.0.1.

Every wait is bounded (Playwright's timeouts, bounded polling loops).
"""

import re
import time

import pytest

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

STEP = re.compile(r"^Step: (\d+)$")


def steps(page) -> int:
    """The step counter of Mesa's Information card."""
    text = page.get_by_text(STEP).inner_text()
    return int(STEP.match(text.strip()).group(1))


def wait_steps(page, predicate, timeout=30.0) -> int:
    deadline = time.monotonic() + timeout
    while True:
        n = steps(page)
        if predicate(n):
            return n
        if time.monotonic() > deadline:
            raise AssertionError(f"the step counter stayed at {n}")
        time.sleep(0.1)


def eventually(check, timeout=30.0):
    """Poll ``check()`` until it is true (the page updates asynchronously); bounded."""
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, f"still false after {timeout} s: {check}"
        time.sleep(0.2)


def series_image(page) -> str:
    """What Vega drew of the price/return/activity plot (its SVG)."""
    return page.locator(".view-series svg.marks").inner_html()


def window_text(page) -> str:
    return page.locator(".series-window").inner_text()


def set_control(page, name, value):
    """Type into one of the market's controls and commit it (Enter)."""
    field = page.locator(f".control-{name} input")
    field.fill(str(value))
    field.press("Enter")


def button(page, name):
    return page.get_by_role("button", name=name, exact=True)


def test_step_and_play_advance_the_counter_and_the_plots(page, tmp_path):
    assert "no step yet" in window_text(page)
    before = series_image(page)
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 100)  # one frame: 100 steps per frame by default
    page.get_by_text("Window: steps 1-100", exact=False).wait_for()
    eventually(lambda: series_image(page) != before)  # Vega redraws after the text changes
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 200)

    set_control(page, "steps_per_frame", 1000)
    time.sleep(0.5)
    button(page, "▶").click()
    n = wait_steps(page, lambda n: n >= 5200, timeout=60)
    playing = series_image(page)
    button(page, "❚❚").click()
    stopped = wait_steps(page, lambda m: m >= n)
    time.sleep(1.5)
    stopped = steps(page)
    time.sleep(1.0)
    assert steps(page) == stopped  # paused: the counter stands still
    assert stopped % 100 == 0
    first, last = map(int, re.search(r"steps (\d+)-(\d+)", window_text(page)).groups())
    assert last == stopped and last - first + 1 == 2000  # the plots keep the last 2000 steps
    if stopped > n:
        eventually(lambda: series_image(page) != playing)

    shot = tmp_path / "dashboard.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 50_000
    print(f"screenshot: {shot}")
    assert page.failed == []  # every asset came from the cache


def test_changing_a_control_rebuilds_the_market(page):
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 100)
    page.get_by_text("10000 traders match").wait_for()
    set_control(page, "value_investors", 200)
    page.get_by_text("5200 traders match").wait_for()
    wait_steps(page, lambda n: n == 0)  # a new market
    page.get_by_text(re.compile(r"(subcritical|supercritical|critical): largest Lyapunov"))\
        .wait_for(timeout=60_000)
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 100)
    # Mesa's Reset builds the market of the current controls again.
    button(page, "Reset").click()
    wait_steps(page, lambda n: n == 0)
    page.get_by_text("5200 traders match").wait_for()


@pytest.mark.parametrize("name, value, message", [
    ("activity", 1.5, "activity: expected an activity probability in [0, 1]"),
    ("value_investors", -3, "value_investors: expected an integer count"),
    ("lag_min", 500, "lag: range (min, max) needs min <= max"),
])
def test_a_bad_value_shows_the_models_error_and_keeps_the_market(page, name, value, message):
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 100)
    set_control(page, name, value)
    error = page.locator(".control-error")
    error.wait_for()
    assert message in error.inner_text()
    assert "last good one" in error.inner_text()
    assert steps(page) == 100  # the same market goes on
    page.get_by_text("10000 traders match").wait_for()
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 200)
    set_control(page, "value_investors" if name != "value_investors" else "activity",
                200 if name != "value_investors" else 0.01)
    # still bad until the bad field is corrected
    assert error.is_visible()


def test_selecting_a_trader_shows_its_state_and_history(page, tmp_path):
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 100)
    page.locator(".trader-select", has_text="#7").first.click()
    panel = page.locator(".view-selected")
    panel.get_by_text("value", exact=True).wait_for()
    assert panel.locator(".selected-row input").input_value() == "7"
    text = panel.inner_text()
    for field in ("capital", "activity", "lag", "holdings", "cash", "activations",
                  "last_order"):
        assert field in text
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 200)
    panel.get_by_text("History: 2 frames").wait_for()
    panel.locator("svg.marks").wait_for()  # its history plot
    panel.screenshot(path=str(tmp_path / "selected-trader.png"))


def choose(page, select_class, option):
    """Pick ``option`` in one of the page's drop-down lists."""
    page.locator(f".{select_class} .v-select__slot").click()
    menu = page.locator(".menuable__content__active")
    menu.locator("[role=option]", has_text=re.compile(f"^{re.escape(option)}$")).click()


def table_column(page, index) -> list[str]:
    cells = page.locator(f".trader-table tbody tr td:nth-child({index + 1})")
    return [c.strip() for c in cells.all_inner_texts()]


def test_the_trader_table_filters_and_sorts(page):
    button(page, "Step").click()
    wait_steps(page, lambda n: n == 100)
    choose(page, "table-kind", "trend")
    page.get_by_text("5000 traders match").wait_for()
    eventually(lambda: set(table_column(page, 1)) == {"trend"})
    choose(page, "table-sort", "lag")
    page.get_by_text("descending").click()
    eventually(lambda: table_column(page, 4)[0] == "100")  # the longest lag first
    lags = [int(v) for v in table_column(page, 4)]
    assert lags == sorted(lags, reverse=True)
    field = page.locator(".table-low input")
    field.fill("95")
    field.press("Enter")
    eventually(lambda: int(page.locator(".table-count").inner_text().split()[0]) < 5000)
    matched = int(page.locator(".table-count").inner_text().split()[0])
    assert 0 < matched
    choose(page, "table-sort", "row")
    page.get_by_text("descending").click()  # ascending rows again: low lags would show
    rows = lambda: [int(v.lstrip("#")) for v in table_column(page, 0)]  # noqa: E731
    eventually(lambda: rows() == sorted(rows()))
    assert min(int(v) for v in table_column(page, 4)) >= 95
