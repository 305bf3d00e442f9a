"""``rfgun report BAG [BAG ...] -o DIR`` and ``rfgun bag info BAG``.

``report`` computes the control-quality figures of ``rfgun sim``'s summary from each bag alone
(:func:`rfgun_ros.runlog.read_run` / :func:`rfgun_ros.runlog.run_quality`, all on the *true*
gun temperature, deviation e = T_g - T_g,SP in mK), prints them as a table and writes

* ``DIR/report.md``   -- the table (Markdown),
* ``DIR/report.json`` -- ``{"runs": [{"label", "bag", <ControlQuality fields>}, ...]}``
  (non-finite figures, e.g. a settling time that never ends, are written as ``null``),
* ``DIR/report.png``  -- a Fig. 16-like plot: T_g - T_g,SP [mK], valve, T_cw, P_for over
  plant time, every bag in the same axes (labels from the bag file names), to compare
  controllers.

The operator's requests recorded by the supervisor (DiagnosticStatus ``rfgun/supervisor/audit``
on /diagnostics: who, what, accepted or refused and why) and its automatic fallbacks are listed
per run (table and JSON key ``audit``).

``bag info`` prints topics, types, counts, time span, size and compression like
``ros2 bag info`` (:func:`rfgun_ros.bag.bag_info`).

A missing or unreadable bag is a :class:`~rfgun_ros.errors.BagError` (one line, exit code 2
through ``rfgun``). Pure module: no rclpy.
"""
from __future__ import annotations

import json
import logging
import math
from datetime import datetime, timezone
from pathlib import Path

from rfgun_ros.errors import BagError, ConfigError

_log = logging.getLogger(__name__)

#: Columns of the report table: (ControlQuality field, header, format).
COLUMNS = (
    ("rms_mK", "RMS [mK]", "{:.3f}"),
    ("peak_mK", "peak [mK]", "{:.3f}"),
    ("inside_band_pct", "inside +-10 mK [%]", "{:.2f}"),
    ("settling_time_s", "settling [s]", "{:.0f}"),
    ("valve_travel", "valve travel [1]", "{:.4f}"),
    ("duration_s", "duration [s]", "{:.1f}"),
    ("samples", "samples", "{:d}"),
)


# ---- argument parsing ---------------------------------------------------------------------------
def register(sub) -> None:
    """Add the ``report`` and ``bag`` (subcommand ``info``) parsers to ``rfgun``."""
    p = sub.add_parser("report", help="control-quality table and Fig. 16-like plot from recorded bags",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("bags", nargs="+", metavar="BAG", help="MCAP bag(s) of plant_sim runs (or bag directories)")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="directory for report.md, report.json, report.png (created if missing)")
    p.add_argument("--skip-s", type=float, default=0.0,
                   help="plant seconds at the start of each run left out of the figures (default 0)")
    p.add_argument("--no-plot", action="store_true", help="do not write DIR/report.png")
    p.add_argument("--title", default="", help="plot title")
    p.set_defaults(func=run_report)

    b = sub.add_parser("bag", help="inspect MCAP bags")
    bsub = b.add_subparsers(dest="bag_command", metavar="BAG_COMMAND")
    i = bsub.add_parser("info", help="topics, types, counts, time span, size, compression of a bag")
    i.add_argument("bag", metavar="BAG", help="MCAP bag (or a rosbag2 directory holding one .mcap)")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=run_bag_info)

    def _bag_help(_args) -> int:
        b.print_help()
        return 2
    b.set_defaults(func=_bag_help)


# ---- helpers ------------------------------------------------------------------------------------
def resolve_bag(path: str | Path) -> Path:
    """The MCAP file of ``path``: the file itself, or the single ``*.mcap`` of a rosbag2
    directory. BagError if it does not exist or a directory holds no / several bags."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag {p} does not exist")
    if p.is_dir():
        found = sorted(p.glob("*.mcap"))
        if len(found) != 1:
            raise BagError(f"bag {p} is a directory with {len(found)} .mcap files; expected exactly 1 "
                           "(name the .mcap file)")
        return found[0]
    return p


def bag_labels(paths) -> list[str]:
    """Plot/table labels from bag file names (stem); where stems repeat (``runs/*/run.mcap``),
    the parent directory name is prefixed; a repeat left after that gets ``#k``."""
    paths = [Path(p) for p in paths]
    stems = [p.stem for p in paths]
    labels = [f"{p.parent.name}/{p.stem}" if stems.count(p.stem) > 1 else p.stem for p in paths]
    out, seen = [], {}
    for lab in labels:
        seen[lab] = seen.get(lab, 0) + 1
        out.append(lab if labels.count(lab) == 1 else f"{lab}#{seen[lab]}")
    return out


def _finite_or_none(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _fmt(field: str, fmt: str, v) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "not settled" if field == "settling_time_s" else "inf"
    return fmt.format(v)


AUDIT_STATUS = "rfgun/supervisor/audit"
SUPERVISOR_STATUS = "rfgun/supervisor"
TRANSITION_STATUS = "rfgun/supervisor/transition"


def operator_audit(bag) -> list[dict]:
    """The supervisor's audit trail of one bag, in order: one dict per request entry with
    ``t_s`` (plant s), ``requested_by``, ``parameter``, ``value``, ``accepted`` (bool), ``reason``;
    and one per automatic fallback (``requested_by`` = "supervisor", ``parameter`` = "mode",
    ``value`` = the mode fallen back to, ``accepted`` True, ``reason`` = the fallback reason); and
    one per transition of the operating modes (issue #11: ``parameter`` = "operating_mode",
    ``value`` = the mode entered, ``reason`` = "transition: FROM -> TO: why")."""
    from rfgun_ros import topics
    from rfgun_ros.bag import read_messages

    out, last_reason = [], ""
    for _t, _ty, _lt, msg in read_messages(str(resolve_bag(bag)), topics=[topics.DIAGNOSTICS]):
        t_s = topics.stamp_to_ns(msg.header.stamp) * 1e-9
        for st in msg.status:
            v = {kv.key: kv.value for kv in st.values}
            if st.name == AUDIT_STATUS:
                out.append({"t_s": t_s, "requested_by": v.get("requested_by", ""),
                            "parameter": v.get("parameter", ""), "value": v.get("value", ""),
                            "accepted": v.get("accepted") == "true", "reason": v.get("reason", "")})
            elif st.name == TRANSITION_STATUS:
                out.append({"t_s": float(v.get("t_s", t_s)), "requested_by": "supervisor",
                            "parameter": "operating_mode", "value": v.get("to", ""), "accepted": True,
                            "reason": f"transition: {v.get('from', '')} -> {v.get('to', '')}: {v.get('reason', '')}"})
            elif st.name == SUPERVISOR_STATUS:
                reason = v.get("fallback_reason", "")
                if reason and reason != last_reason:
                    out.append({"t_s": t_s, "requested_by": "supervisor", "parameter": "mode",
                                "value": v.get("mode", ""), "accepted": True, "reason": f"fallback: {reason}"})
                last_reason = reason
    return out


def audit_markdown(rows) -> str:
    """One Markdown table of every run's audit (empty string if no run has one)."""
    lines = []
    for r in rows:
        for a in r.get("audit", []):
            lines.append(f"| {r['label']} | {a['t_s']:.0f} | {a['requested_by']} | {a['parameter']} | "
                         f"{a['value']} | {'accepted' if a['accepted'] else 'refused'} | {a['reason']} |")
    if not lines:
        return ""
    return "\n".join(["| run | t [s] | requested by | parameter | value | result | reason |",
                      "|---|---:|---|---|---|---|---|", *lines]) + "\n"


def report_rows(bags, skip_s: float = 0.0) -> list[dict]:
    """One dict per bag: ``label``, ``bag`` (path) and the ControlQuality fields (units in the
    field names: mK, %, s, fraction of valve stroke)."""
    from rfgun_ros.runlog import read_run, run_quality

    if not (isinstance(skip_s, (int, float)) and math.isfinite(skip_s) and skip_s >= 0):
        raise ConfigError(f"--skip-s = {skip_s}: expected plant seconds >= 0")
    files = [resolve_bag(b) for b in bags]
    rows = []
    for label, f in zip(bag_labels(files), files):
        series = read_run(f)
        q = run_quality(series, skip_s=skip_s)
        rows.append({"label": label, "bag": str(f), **q.as_dict(), "audit": operator_audit(f), "_series": series})
    return rows


def markdown_table(rows) -> str:
    """The report table in Markdown (one row per bag)."""
    head = ["run", *[h for _, h, _ in COLUMNS]]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * len(COLUMNS)) + "|"]
    for r in rows:
        cells = [r["label"], *[_fmt(k, fmt, r[k]) for k, _, fmt in COLUMNS]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def text_table(rows) -> str:
    """The report table aligned for a terminal."""
    head = ["run", *[h for _, h, _ in COLUMNS]]
    body = [[r["label"], *[_fmt(k, fmt, r[k]) for k, _, fmt in COLUMNS]] for r in rows]
    widths = [max(len(row[c]) for row in [head, *body]) for c in range(len(head))]
    def line(cells):
        return "  ".join(c.ljust(w) if j == 0 else c.rjust(w) for j, (c, w) in enumerate(zip(cells, widths)))
    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, body)]) + "\n"


# ---- report -------------------------------------------------------------------------------------
def write_report(bags, out_dir, *, skip_s: float = 0.0, plot: bool = True, title: str = "") -> dict:
    """Compute the figures of every bag and write report.md / report.json (/ report.png).

    Returns the JSON document (``{"skip_s", "runs": [...], "files": {...}}``).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"-o {out}: exists and is not a directory")
    rows = report_rows(bags, skip_s=skip_s)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"-o {out}: cannot create the output directory: {exc.strerror or exc}") from exc
    files = {"markdown": str(out / "report.md"), "json": str(out / "report.json")}
    if plot:
        from rfgun_ros.runlog import plot_runs
        plot_runs({r["label"]: r["_series"] for r in rows}, out / "report.png",
                  title=title or "T_g - T_g,SP (true) per run, cf. Fig. 16")
        files["png"] = str(out / "report.png")
    doc = {"skip_s": float(skip_s),
           "runs": [{k: (_finite_or_none(v) if k != "audit" else v) for k, v in r.items() if not k.startswith("_")}
                    for r in rows],
           "files": files}
    md = ["# rfgun_ros control-quality report", "",
          "Figures on the true gun temperature, e = T_g - T_g,SP (Sec. 1: +-10 mK band); settling "
          "to +-1 mK; valve travel = sum |delta alpha_v|.", ""]
    if skip_s:
        md += [f"First {skip_s:g} s of plant time of each run left out.", ""]
    md += [markdown_table(rows), "", "| run | bag |", "|---|---|",
           *[f"| {r['label']} | `{r['bag']}` |" for r in rows], ""]
    audit = audit_markdown(rows)
    if audit:
        md += ["## Operator requests and fallbacks (supervisor audit)", "", audit, ""]
    if plot:
        md += ["![T_g - T_g,SP, valve, T_cw, P_for](report.png)", ""]
    Path(files["markdown"]).write_text("\n".join(md), encoding="utf-8")
    Path(files["json"]).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    doc["_rows"] = rows
    return doc


def run_report(args) -> int:
    doc = write_report(args.bags, args.output, skip_s=args.skip_s, plot=not args.no_plot, title=args.title)
    print(text_table(doc["_rows"]), end="")
    for r in doc["_rows"]:
        for a in r["audit"]:
            print(f"{r['label']}: t = {a['t_s']:.0f} s: {a['requested_by']}: {a['parameter']} = {a['value']} "
                  + ("accepted" if a["accepted"] else f"refused ({a['reason']})")
                  + (f" ({a['reason']})" if a["accepted"] and a["reason"].startswith(("fallback", "transition"))
                     else ""))
    for kind, path in doc["files"].items():
        print(f"{kind}: {path}")
    return 0


# ---- bag info -----------------------------------------------------------------------------------
def _human_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    raise AssertionError("unreachable")


def _time(ns) -> str:
    if ns is None:
        return "-"
    s = ns * 1e-9
    text = f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} s"
    if s > 946_684_800:  # after 2000-01-01: a wall-clock stamp, show the date too
        text += f" ({datetime.fromtimestamp(s, tz=timezone.utc):%Y-%m-%d %H:%M:%S.%f} UTC)"
    return text


def format_bag_info(info: dict) -> str:
    """``ros2 bag info``-like text of :func:`rfgun_ros.bag.bag_info`'s dict."""
    comp = info["compression"] or "none"
    lines = [
        f"Files:             {info['path']}",
        f"Bag size:          {_human_size(info['size_bytes'])} ({info['size_bytes']} bytes)",
        "Storage id:        mcap",
        f"Profile:           {info.get('profile') or '-'}  (library: {info.get('library') or '-'})",
        f"Duration:          {info['duration_s']:.9f} s",
        f"Start:             {_time(info['start_time_ns'])}",
        f"End:               {_time(info['end_time_ns'])}",
        f"Messages:          {info['message_count']}",
        f"Compression:       {comp} ({info['chunk_count']} chunks)",
        f"Complete:          {'yes (summary section)' if info['complete'] else 'no (no summary: scanned; recorder killed?)'}",
    ]
    topics = info["topics"]
    if not topics:
        lines.append("Topic information: (none)")
    else:
        wt = max(len(t) for t in topics)
        wy = max(len(d["type"]) for d in topics.values())
        wc = max(len(str(d["count"])) for d in topics.values())
        for j, (name, d) in enumerate(sorted(topics.items())):
            lead = "Topic information: " if j == 0 else " " * 19
            lines.append(f"{lead}Topic: {name.ljust(wt)} | Type: {d['type'].ljust(wy)} | "
                         f"Count: {str(d['count']).rjust(wc)} | Serialization Format: {d['message_encoding']}")
    return "\n".join(lines) + "\n"


def run_bag_info(args) -> int:
    from rfgun_ros.bag import bag_info

    info = bag_info(resolve_bag(args.bag))
    if args.json:
        print(json.dumps(info, indent=1))
    else:
        print(format_bag_info(info), end="")
    return 0
