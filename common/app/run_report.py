"""Run outputs: metrics.json, CSV time series, plots like the paper's Fig. 5 and 7, an HTML page.

CSV files have a header row and load in one line:
``numpy.genfromtxt("slave.csv", delimiter=",", names=True)`` or
``pandas.read_csv("slave.csv")``.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from master.series import MASTER_COLUMNS
from slave.series import SLAVE_COLUMNS


ALIGNED_COLUMNS = ("t_cmd", "t_s", "f_v", "f_s", "x_v", "x_s", "x_m", "contact", "evaluated")


def write_run(out: Path, metrics: dict, master: dict, slave: dict, aligned: dict, *, title: str, heading: str,
              images: list[str] = (), notes: list[str] = (), plots: bool = True) -> None:
    """The one run report, for ``teleop sim`` and ``teleop demo`` alike: metrics.json, master.csv, slave.csv,
    aligned.csv and, with ``plots``, fig5.png, fig7.png and index.html (``heading — title``)."""
    write_metrics(out / "metrics.json", metrics)
    write_csv(out / "master.csv", master, MASTER_COLUMNS)
    write_csv(out / "slave.csv", slave, SLAVE_COLUMNS)
    write_csv(out / "aligned.csv", aligned, ALIGNED_COLUMNS)
    if plots:
        plot_fig5(out / "fig5.png", master, aligned, title)
        plot_fig7(out / "fig7.png", aligned, title)
        write_html(out / "index.html", f"{heading} — {title}", metrics, ["fig5.png", "fig7.png"] + list(images),
                   list(notes) + ["slave.csv has columns t, x, f: `teleop diagnose slave.csv` analyses it"])


def write_csv(path: Path, cols: dict[str, np.ndarray], names=None) -> Path:
    names = list(names or cols.keys())
    data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return path


def write_metrics(path: Path, metrics: dict) -> Path:
    path.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return path


def _decimate(n: int, target: int = 20000) -> slice:
    return slice(None, None, max(1, n // target))


def plot_fig5(path: Path, master: dict, aligned: dict, title: str) -> Path:
    """Force and position of master, virtual arm and slave against command time (like Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    sm = _decimate(len(master["t"]))
    sa = _decimate(len(aligned["t_cmd"]))
    a1.plot(master["t"][sm], master["f_reflected"][sm], label="reflected to operator (virtual f_v)", lw=1.2)
    a1.plot(aligned["t_cmd"][sa], aligned["f_s"][sa], label="slave measured (aligned by command)", lw=1.0, alpha=0.8)
    if "target_N" in master:
        a1.plot(master["t"][sm], master["target_N"][sm], ":", color="gray", lw=0.8, label="operator's target")
    a1.set_ylabel("force (N)")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title(title)
    a2.plot(master["t"][sm], 1000 * master["x_m"][sm], label="master x_m", lw=1.0)
    a2.plot(master["t"][sm], 1000 * master["x_v"][sm], label="virtual arm x_v", lw=1.0)
    a2.plot(aligned["t_cmd"][sa], 1000 * aligned["x_s"][sa], label="slave x_s (aligned)", lw=1.0, alpha=0.8)
    if "env_rest_m" in master:
        a2.plot(master["t"][sm], 1000 * master["env_rest_m"][sm], "--", lw=0.8, label="virtual environment position")
    a2.set_ylabel("position (mm)")
    a2.set_xlabel("master time of the command (s)")
    a2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_fig7(path: Path, aligned: dict, title: str) -> Path:
    """Virtual force against the actual force of the slave and their error (like Fig. 7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    ok = np.isfinite(aligned["t_cmd"])
    t = aligned["t_cmd"][ok]
    fv = aligned["f_v"][ok]
    fs = aligned["f_s"][ok]
    ev = aligned["evaluated"][ok] > 0.5
    s = _decimate(len(t))
    a1.plot(t[s], fv[s], "--", label="virtual force f_v", lw=1.2)
    a1.plot(t[s], fs[s], label="actual force f_s", lw=1.0)
    a1.set_ylabel("force (N)")
    a1.set_title(title)
    a1.legend(loc="upper right", fontsize=8)
    err = np.where(ev, fv - fs, np.nan)
    a2.plot(t[s], (fv - fs)[s], color="lightgray", lw=0.8, label="error (all)")
    a2.plot(t[s], err[s], color="C3", lw=0.8, label="error (evaluated: contact, after warm-up)")
    a2.set_ylabel("f_v − f_s (N)")
    a2.set_xlabel("master time of the command (s)")
    a2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_html(path: Path, title: str, metrics: dict, images: list[str], notes: list[str] | None = None) -> Path:
    rows = "".join(
        f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(json.dumps(v) if isinstance(v, (dict, list)) else str(v))}</td></tr>"
        for k, v in metrics.items()
    )
    imgs = "".join(f'<figure><img src="{html.escape(i)}" style="max-width:100%"><figcaption>{html.escape(i)}</figcaption></figure>' for i in images)
    nts = "".join(f"<li>{html.escape(n)}</li>" for n in (notes or []))
    path.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}td{padding:2px 8px;border-bottom:1px solid #ddd}</style>"
        f"</head><body><h1>{html.escape(title)}</h1><ul>{nts}</ul>{imgs}<h2>metrics.json</h2><table>{rows}</table></body></html>\n"
    )
    return path
