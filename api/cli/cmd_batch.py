"""``omniplan batch``: evaluate maps × queries on local processes or a Dask cluster."""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from api.cli.options import (
    MaxSpeedOption,
    VehicleOption,
    check_max_speed,
    flag,
    load_vehicle,
)
from api.cli.progress import progress, step


def _load_maps(paths: list[Path], example: bool, cell_size_m: float | None) -> dict[str, Any]:
    from planner.maps import load_example, load_map

    maps: dict[str, Any] = {}
    if example:
        maps["example"] = load_example()
    for p in paths:
        key = p.stem if p.stem not in maps else str(p)
        maps[key] = load_map(p, cell_size_m=cell_size_m)
    if not maps:
        raise typer.BadParameter("give at least one MAP file or --example")
    return maps


def _median_ratio(results: list[dict[str, Any]]) -> float | None:
    """Median planned length / the scenarios' optimal length (``None`` without scenarios)."""
    ratios = sorted(r["length_ratio"] for r in results if r.get("length_ratio") is not None)
    if not ratios:
        return None
    mid = len(ratios) // 2
    return ratios[mid] if len(ratios) % 2 else 0.5 * (ratios[mid - 1] + ratios[mid])


MapsArgument = Annotated[list[Path] | None, typer.Argument(help="Map files (any format).")]
IncludeExampleOption = Annotated[bool, flag(help="Include the bundled example map.")]
ScenOption = Annotated[Path | None, typer.Option(help="Moving AI .scen file with the queries.")]
RandomOption = Annotated[
    int, typer.Option(min=0, help="N random valid queries per map (without --scen).")
]
SeedOption = Annotated[int, typer.Option(min=0, help="Seed of the random queries.")]
LimitOption = Annotated[int | None, typer.Option(min=1, help="Use only the first N scenario rows.")]
BatchCellSizeOption = Annotated[
    float | None, typer.Option(min=0.0, help="Moving AI cell size (m).")
]
WorkersOption = Annotated[int, typer.Option(min=0, help="Local processes (0: in-line).")]
DaskOption = Annotated[str | None, typer.Option(help="Dask scheduler address (tcp://host:8786).")]


def _prepare(
    loaded: dict[str, Any],
    vehicle: Any,
    scen: Path | None,
    cell_size_m: float | None,
    limit: int | None,
    n_random: int,
    seed: int,
) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """Each map prepared for ``vehicle`` and its queries (the scenario's rows, else random)."""
    from planner.batch import random_queries, scenario_queries
    from planner.maps import LocalisationSettings, MapError, load_scenarios
    from planner.pipeline import prepare_map

    prepared: dict[str, Any] = {}
    queries: dict[str, list[Any]] = {}
    for key, m in loaded.items():
        prepared[key] = prepare_map(m, vehicle, m.localisation or LocalisationSettings())
        if scen is not None:
            try:
                rows = load_scenarios(scen, cell_size_m=cell_size_m)
            except MapError as exc:
                raise typer.BadParameter(str(exc)) from None
            queries[key] = scenario_queries(rows, limit=limit)
        else:
            queries[key] = random_queries(prepared[key].territory.geometry, n_random, seed)
    return prepared, queries


def _print_report(report: Any) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="batch results per map")
    columns = ("map", "queries", "success", "mean s", "p50 s", "p95 s", "min Fz margin N")
    for col in (*columns, "length / optimal p50"):
        table.add_column(col)

    def fmt(v: float | None) -> str:
        return "—" if v is None else f"{v:.2f}"

    for key, agg in report.aggregates.items():
        pct = agg.duration_percentiles_s
        table.add_row(
            key,
            str(agg.n_queries),
            f"{100 * agg.success_rate:.0f} %",
            fmt(agg.mean_duration_s),
            fmt(pct.get("p50")),
            fmt(pct.get("p95")),
            fmt(agg.min_fz_margin_n),
            fmt(_median_ratio(report.results[key])),
        )
    Console().print(table)


@contextlib.contextmanager
def _lane_threads(workers: int) -> Iterator[None]:
    """While the batch runs, processes spawned from here (the local pool's, started with its
    first items) inherit ``NUMBA_NUM_THREADS`` = their share of the cores for their simulation
    lanes, so ``workers`` of them do not oversubscribe the machine; a count the caller set is
    kept. ``workers`` 0: nothing changes."""
    if workers <= 0 or "NUMBA_NUM_THREADS" in os.environ:
        yield
        return
    from api.jobs import worker_threads

    os.environ["NUMBA_NUM_THREADS"] = str(worker_threads(workers))
    try:
        yield
    finally:
        os.environ.pop("NUMBA_NUM_THREADS", None)


def batch_command(
    maps: MapsArgument = None,
    example: IncludeExampleOption = False,
    scen: ScenOption = None,
    random: RandomOption = 10,
    seed: SeedOption = 0,
    limit: LimitOption = None,
    cell_size: BatchCellSizeOption = None,
    workers: WorkersOption = 2,
    dask: DaskOption = None,
    as_json: Annotated[bool, flag("--json", help="Print the full report.")] = False,
    vehicle_file: VehicleOption = None,
    max_speed: MaxSpeedOption = None,
) -> None:
    """Plan many queries on many maps; report per-map success rate, durations, margins."""
    from rich.console import Console

    from api.jobs import make_executor
    from planner.batch import run_batch
    from planner.maps import MapError
    from planner.pipeline import PlanOptions

    console = Console(stderr=True)
    profile = load_vehicle(vehicle_file)
    options = PlanOptions(vehicle=profile, max_speed_mps=check_max_speed(max_speed))
    try:
        loaded = _load_maps(list(maps or []), example, cell_size)
    except MapError as exc:
        raise typer.BadParameter(str(exc)) from None
    if scen is not None and cell_size is None:
        raise typer.BadParameter("--scen needs --cell-size (metres per Moving AI cell)")
    with step(console, "preparing maps (territory, skeleton, weights)"):
        prepared, queries = _prepare(loaded, profile.vehicle, scen, cell_size, limit, random, seed)
    total = sum(len(q) for q in queries.values())
    executor = make_executor(workers, dask) if (workers > 0 or dask) else None
    try:
        with (
            _lane_threads(workers if executor is not None and not dask else 0),
            progress(console, "planned", total) as bar,
        ):
            report = run_batch(
                prepared,
                queries,
                options,
                profile.vehicle.f_safe,
                executor=executor,
                on_result=bar.advance,
            )
    finally:
        if executor is not None:
            executor.shutdown()
    if as_json:
        typer.echo(json.dumps(report.to_dict(), default=float))
        return
    _print_report(report)


def register(app: typer.Typer) -> None:
    """Add ``batch`` to the ``omniplan`` app."""
    app.command("batch")(batch_command)
