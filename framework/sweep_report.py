"""A sweep's progress bar, its tables (parquet + CSV), the summary and the plots."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from pfslam import results


class SweepProgress:
    """A rich progress bar over the cells: done / running / failed and the ETA."""

    def __init__(self, cells: int, dead_reckoning: int, enabled: bool = True) -> None:
        self.total, self.n_dr, self.enabled = cells, dead_reckoning, enabled
        self.done = self.failed = self.dr_done = 0
        self.running: set[str] = set()
        self.lock = threading.Lock()  # topic events arrive on the client's event-loop thread
        self.progress = self.task = None

    def start(self) -> None:
        if not self.enabled:
            return
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        progress = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[state]}"), TimeElapsedColumn(),
                            TextColumn("ETA"), TimeRemainingColumn())
        # the task exists before the bar is shown or refreshed from a completion callback
        self.task = progress.add_task("sweep", total=max(self.total, 1), state=self._state())
        progress.start()
        self.progress = progress

    def _state(self) -> str:
        dr = f" · dead reckoning {self.dr_done}/{self.n_dr}" if self.n_dr else ""
        return f"running {len(self.running)} · failed {self.failed}{dr}"

    def _refresh(self) -> None:
        if self.progress is not None and self.task is not None:
            self.progress.update(self.task, completed=self.done, state=self._state())

    def started(self, key: str) -> None:
        with self.lock:
            self.running.add(key)
            self._refresh()

    def finished(self, key: str, kind: str, ok: bool) -> None:
        with self.lock:
            self.running.discard(key)
            if kind == "cell":
                self.done += 1
                self.failed += not ok
            else:
                self.dr_done += 1
            self._refresh()

    def stop(self) -> None:
        if self.progress is not None:
            self.progress.stop()


# --------------------------------------------------------------------------- tables


def frame(rows: list[dict[str, Any]]):
    import pandas as pd

    df = pd.DataFrame(rows)
    for col in df.columns:  # parquet wants one type per column: mixed values become text
        if df[col].dtype == object:
            kinds = {type(v) for v in df[col] if v is not None and v == v}
            if len(kinds) > 1:
                df[col] = [None if v is None else str(v) for v in df[col]]
    return df


def write_tables(out: Path, rows: list[dict[str, Any]]) -> None:
    """``results.parquet`` and ``results.csv``, each replaced atomically."""
    df = frame(rows)
    with results.atomic_path(out / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    with results.atomic_path(out / "results.csv") as tmp:
        df.to_csv(tmp, index=False)


def read_table(out: Path):
    import pandas as pd

    return pd.read_parquet(Path(out) / "results.parquet")


def summary(rows: list[dict[str, Any]], metric: str):
    """Per config x set x data set: cells ok / all, median and worst of ``metric``, median dead
    reckoning, median ms per scan (a rich Table)."""
    import numpy as np
    from rich.table import Table

    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["config"], r.get("set") or "", r["dataset"]), []).append(r)
    t = Table(title=f"pfslam sweep: {metric} (m)")
    for col in ("config", "set", "data set", "ok", "median", "worst", "dead reckoning", "ms/scan"):
        t.add_column(col, justify="left" if col in ("config", "set", "data set") else "right")
    dr_metric = "dr_" + metric

    def med(vals: list[float], fn=np.median) -> str:
        v = [x for x in vals if x is not None and x == x]
        return f"{fn(v):.3f}" if v else "-"

    for (cfg, st, ds), rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        t.add_row(cfg, st, ds, f"{len(ok)}/{len(rs)}", med([r.get(metric) for r in ok]),
                  med([r.get(metric) for r in ok], np.max), med([r.get(dr_metric) for r in ok]),
                  med([r.get("ms_per_scan") for r in ok]).replace(".000", ""))
    return t


# --------------------------------------------------------------------------- plots


def write_plots(out: Path, rows: list[dict[str, Any]], metric: str) -> list[Path]:
    """``ate_boxplot.png`` (per data set, one box per config and set), ``ate_vs_particles.png``
    and ``time_vs_particles.png`` (the median over seeds per config x data set, with the range)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if r.get("status") == "ok" and r.get(metric) is not None]
    if not ok:
        return []
    written = []
    datasets = list(dict.fromkeys(r["dataset"] for r in ok))
    fig, axes = plt.subplots(1, len(datasets), figsize=(max(4.0, 3.2 * len(datasets)), 4.2),
                             squeeze=False)
    for ax, ds in zip(axes[0], datasets):
        labels = list(dict.fromkeys(_series(r) for r in ok if r["dataset"] == ds))
        vals = [[r[metric] for r in ok if r["dataset"] == ds and _series(r) == lb] for lb in labels]
        ax.boxplot(vals)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right", fontsize=7)
        ax.set_title(ds, fontsize=9)
        ax.set_ylabel(f"{metric} (m)")
    fig.tight_layout()
    written.append(_save(fig, out / "ate_boxplot.png"))
    for name, col, unit in (("ate_vs_particles.png", metric, "m"),
                            ("time_vs_particles.png", "ms_per_scan", "ms per scan")):
        fig, ax = plt.subplots(figsize=(6.0, 4.2))
        for lb in dict.fromkeys(f"{r['config']} · {r['dataset']}" for r in ok):
            rs = [r for r in ok if f"{r['config']} · {r['dataset']}" == lb and r.get(col) is not None]
            ns = sorted({r["particles"] for r in rs})
            v = [np.array([r[col] for r in rs if r["particles"] == n]) for n in ns]
            line = ax.plot(ns, [np.median(a) for a in v], marker="o", label=lb)[0]
            ax.fill_between(ns, [a.min() for a in v], [a.max() for a in v], alpha=0.15,
                            color=line.get_color())
        ax.set_xlabel("particles")
        ax.set_ylabel(f"{col} ({unit})")
        if len({r["particles"] for r in ok}) > 1:
            ax.set_xscale("log")
        ax.legend(fontsize=7)
        fig.tight_layout()
        written.append(_save(fig, out / name))
    return written


def _series(r: dict[str, Any]) -> str:
    return r["config"] + (f" ({r['set']})" if r.get("set") else "")


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    with results.atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
