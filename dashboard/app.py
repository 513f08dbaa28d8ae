"""The Solara page: Mesa's ``SolaraViz`` around a :class:`~dashboard.logic.DashboardMarket`.

Mesa's SolaraViz gives the app bar, the Step / Play-Pause / Reset buttons, its play interval
and render interval sliders and the step counter ("Step: N", in market steps). This module adds
the market's own controls (in the sidebar) and its views (in the main area):

* log price against log value, returns and the active traders of each kind over the last
  :data:`~dashboard.logic.WINDOW` steps;
* lambda_1 of the current population with its sign spelled out, and the critical capital
  (computed in a background task, cached per settings);
* a histogram of holdings;
* the trader table (filter by kind and by a column's range, sort by any column) and the
  selected trader's state and history.

Serve it with :func:`dashboard.serve` (or ``solara run dashboard.app``); in Jupyter::

    from dashboard import page
    page
"""

from __future__ import annotations

import dataclasses
import math
import warnings

# Mesa's ComponentsView calls a hook after an early return (harmless here: the page passes it
# no components, always); Solara's hook checker warns about it when Mesa's module is loaded.
warnings.filterwarnings("ignore", message=r".*ComponentsView: `use_state` found despite")

import numpy as np  # noqa: E402
import solara  # noqa: E402
import solara.lab  # noqa: E402
import solara.widgets  # noqa: E402
from mesa.visualization import SolaraViz  # noqa: E402
from mesa.visualization.utils import update_counter  # noqa: E402

from market.model import ENGINES  # noqa: E402

from .logic import (  # noqa: E402
    TABLE_COLUMNS, WINDOW, DashboardMarket, Session, Settings, build_market,
    check_engine, check_steps_per_frame, criticality, history_spec, holdings_spec,
    series_spec, trader_state, trader_table, window,
)

__all__ = ["Page", "page", "TITLE"]


TITLE = "Farmer market (Carvalho 2001)"

#: Controls of the market, in the order shown: (field of Settings, label, integer?).
MARKET_CONTROLS = (
    ("value_investors", "Value investors", True),
    ("trend_followers", "Trend followers", True),
    ("capital", "Capital c", False),
    ("activity", "Activity p", False),
    ("lag_min", "Lag min", True),
    ("lag_max", "Lag max", True),
    ("liquidity", "Liquidity lambda", False),
    ("value_noise", "Value noise sigma_eta", False),
    ("price_noise", "Price noise sigma_xi", False),
    ("seed", "Seed", True),
)

#: Rows of the trader table shown at once.
TABLE_ROWS = 25


def _plot(spec: dict):
    # Vega-Lite draws in the browser: the server only sends the numbers of the window.
    return solara.widgets.VegaLite.element(spec=spec)


@solara.component
def MarketControls(session: Session, market: solara.Reactive, message: solara.Reactive):
    """The market's parameters; any change rebuilds the market, a bad one shows why."""
    raw = solara.use_reactive(dataclasses.asdict(session.settings))

    def change(name, value):
        raw.value = {**raw.value, name: value}
        if value is None:
            message.value = f"{name}: a value is needed"
            return
        built, error = build_market(session, Settings(**raw.value))
        if error is not None:
            message.value = error
            return
        message.value = None
        market.value = built

    with solara.Card("Market"):
        for name, label, integer in MARKET_CONTROLS:
            widget = solara.InputInt if integer else solara.InputFloat
            widget(label, value=raw.value[name], on_value=lambda v, n=name: change(n, v),
                   optional=True, continuous_update=False, classes=[f"control-{name}"])
        run = solara.use_reactive({"steps_per_frame": session.steps_per_frame,
                                   "engine": session.engine})

        def change_run(name, value):
            run.value = {**run.value, name: value}
            try:
                if name == "steps_per_frame":
                    session.steps_per_frame = check_steps_per_frame(value)
                else:
                    session.engine = check_engine(value)
            except ValueError as exc:
                message.value = str(exc)
                return
            message.value = None

        solara.InputInt("Steps per frame", value=run.value["steps_per_frame"],
                        on_value=lambda v: change_run("steps_per_frame", v), optional=True,
                        continuous_update=False, classes=["control-steps_per_frame"])
        solara.Select("Engine", value=run.value["engine"], values=list(ENGINES),
                      on_value=lambda v: change_run("engine", v), dense=True,
                      classes=["control-engine"])
        if message.value:
            solara.Error(f"Not applied: {message.value}. The market shown is the last good one.",
                         classes=["control-error"])


@solara.component
def SeriesView(model: DashboardMarket):
    """Log price and log value, returns, active traders: the last WINDOW steps."""
    update_counter.get()
    w = window(model, WINDOW)
    shown = (f"steps {int(w['step'][0])}-{int(w['step'][-1])}" if w["step"].size
             else "no step yet")
    with solara.Card("Price, value, returns, activity", classes=["view-series"]):
        _plot(series_spec(model))
        solara.Text(f"Window: {shown} (last {WINDOW} steps at most).",
                    classes=["series-window"])


@solara.component
def StatusView(model: DashboardMarket):
    """The market's stop reason (divergence), if any."""
    update_counter.get()
    if model.error:
        solara.Error(model.error, classes=["market-error"])


@solara.component
def CriticalityView(model: DashboardMarket):
    """lambda_1 with its sign word and the critical capital, computed in the background."""
    settings = model.settings
    task = solara.lab.use_task(lambda: criticality(settings), dependencies=[settings],
                               prefer_threaded=True, raise_error=False)
    with solara.Card("Criticality of this population", classes=["view-criticality"]):
        if task.finished and task.value is not None:
            res = task.value
            if math.isnan(res.exponent):
                solara.Warning(f"lambda_1 not computed: {res.message}")
            else:
                solara.v.Html(tag="div", class_="criticality-word", children=[
                    solara.v.Html(tag="b", children=[res.word]),
                    f": largest Lyapunov exponent lambda_1 = {res.exponent:.4g} "
                    f"+/- {res.stderr:.2g} ({res.steps} steps; critical when "
                    f"|lambda_1| < 2 stderr)"])
            if math.isnan(res.critical_capital):
                solara.Text(f"Critical capital: not found. {res.message}")
            else:
                solara.Text(
                    f"Critical capital for these counts, activity, lags and liquidity: "
                    f"c* = {res.critical_capital:.4g} +/- {res.critical_capital_stderr:.2g} "
                    f"(capital now: {settings.capital:g})", classes=["critical-capital"])
        elif task.error:
            solara.Error(f"lambda_1 failed: {task.exception}")
        else:
            solara.Text("Computing lambda_1 and the critical capital...")


@solara.component
def HoldingsView(model: DashboardMarket):
    """Histogram of the traders' holdings, per kind."""
    update_counter.get()
    with solara.Card("Holdings", classes=["view-holdings"]):
        _plot(holdings_spec(model))


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"{value:.5g}"
    return str(value)


@solara.component
def TraderTable(model: DashboardMarket, selected: solara.Reactive):
    """Filterable, sortable table of the traders; a row's button selects that trader."""
    update_counter.get()
    kinds = ["all", *sorted(set(model.trader_book.kinds().tolist()))]
    kind = solara.use_reactive("all")
    sort_by = solara.use_reactive("row")
    descending = solara.use_reactive(False)
    column = solara.use_reactive("lag")
    low = solara.use_reactive(None)
    high = solara.use_reactive(None)
    numeric = [c for c in TABLE_COLUMNS if c not in ("kind", "active")]
    error = None
    try:
        table, matched = trader_table(model.trader_frame(), kind.value, sort_by.value,
                                      descending.value, column.value, low.value, high.value,
                                      TABLE_ROWS)
    except ValueError as exc:
        error = str(exc)
        table, matched = trader_table(model.trader_frame(), limit=TABLE_ROWS)

    def select(row):
        selected.value = row

    with solara.Card("Traders", classes=["view-traders"]):
        with solara.Row():
            solara.Select("Kind", value=kind, values=kinds, dense=True,
                          classes=["table-kind"])
            solara.Select("Sort by", value=sort_by, values=list(TABLE_COLUMNS), dense=True,
                          classes=["table-sort"])
            solara.Checkbox(label="descending", value=descending)
        with solara.Row():
            solara.Select("Filter column", value=column, values=numeric, dense=True)
            solara.InputFloat("from", value=low, optional=True, dense=True,
                              classes=["table-low"])
            solara.InputFloat("to", value=high, optional=True, dense=True,
                              classes=["table-high"])
        if error:
            solara.Error(error)
        solara.Text(f"{matched} traders match; the first {len(table)} are shown.",
                    classes=["table-count"])
        head = solara.v.Html(tag="thead", children=[solara.v.Html(tag="tr", children=[
            solara.v.Html(tag="th", children=[c]) for c in TABLE_COLUMNS])])
        rows = []
        for rec in table.itertuples(index=False):
            row = int(rec.row)
            button = solara.Button(f"#{row}", on_click=lambda r=row: select(r), text=True,
                                   small=True, classes=["trader-select"])
            cells = [solara.v.Html(tag="td", children=[button])] + [
                solara.v.Html(tag="td", children=[_cell(v)]) for v in rec[1:]]
            rows.append(solara.v.Html(tag="tr", children=cells))
        body = solara.v.Html(tag="tbody", children=rows)
        with solara.Div(style={"overflow-x": "auto"}):
            solara.v.SimpleTable(dense=True, children=[head, body], class_="trader-table")


@solara.component
def SelectedTrader(model: DashboardMarket, selected: solara.Reactive):
    """The selected trader's state now and its history since it was selected."""
    update_counter.get()
    row = selected.value
    with solara.Card("Selected trader", classes=["view-selected"]):
        solara.InputInt("Trader row", value=row, optional=True,
                        on_value=lambda v: selected.set(v), dense=True,
                        classes=["selected-row"])
        if row is None:
            solara.Text("Select a trader in the table (its #row button) or type its row.")
            return
        if not 0 <= row < model.trader_book.n:
            solara.Error(f"trader row: expected 0 .. {model.trader_book.n - 1}, got {row}")
            return
        state = trader_state(model, row)
        solara.v.SimpleTable(dense=True, class_="selected-state", children=[
            solara.v.Html(tag="tbody", children=[
                solara.v.Html(tag="tr", children=[
                    solara.v.Html(tag="th", children=[key]),
                    solara.v.Html(tag="td", children=[_cell(value)])])
                for key, value in state.items()])])
        history = list(model.history)
        if len(history) > 1:
            _plot(history_spec(history))
        solara.Text(f"History: {len(history)} frames recorded since it was selected.",
                    classes=["selected-history"])


@solara.component
def FrameShown(model: DashboardMarket):
    """Tells the market when a frame has been rendered (the effect runs after the render)."""
    counter = update_counter.get()
    solara.use_effect(model.shown, [counter, model])


@solara.component
def Page():
    """The whole page: Mesa's SolaraViz (buttons, step counter) plus the market's views."""
    session = solara.use_memo(Session, [])
    market = solara.use_memo(lambda: solara.Reactive(DashboardMarket(session)), [])
    message = solara.use_reactive(None)
    selected = solara.use_reactive(None)

    def follow(row):
        # The market records the selected trader after each frame (it keeps no history).
        session.selected = row
        market.value.record_selected()

    solara.use_effect(lambda: follow(selected.value), [selected.value, market.value])

    with solara.Sidebar():
        MarketControls(session, market, message)
    model = market.value
    SolaraViz(market, components=[], model_params={"session": session}, name=TITLE,
              play_interval=20)
    with solara.Column(classes=["farmer-dashboard"]):
        StatusView(model)
        with solara.Columns([3, 2]):
            SeriesView(model)
            with solara.Column():
                CriticalityView(model)
                HoldingsView(model)
        with solara.Columns([3, 2]):
            TraderTable(model, selected)
            SelectedTrader(model, selected)
    FrameShown(model)


page = Page()
