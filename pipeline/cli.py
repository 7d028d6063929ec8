"""The ``scanmend`` command line: a thin layer over :mod:`pipeline.runner`."""

from __future__ import annotations

import functools
import json
import os
import sys
from pathlib import Path

import click
import numpy as np

from stages.base import StageError
from stages.load import SUPPORTED_EXTENSIONS, ScanReadError, ScanWriteError

from . import __version__
from .config import ConfigError, parse_setting
from .registry import KINDS, STAGES

# exit codes: 1 for a bad scan or a failed repair, 2 for usage and config errors (as click does)
EXIT_SCAN, EXIT_USAGE = 1, 2


def _fail(message: str, code: int):
    click.echo(f"scanmend: error: {message}", err=True)
    sys.exit(code)


def friendly_errors(fn):
    """One line on stderr, no traceback, for every error a user can cause (SCANMEND_DEBUG=1 re-raises)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException, SystemExit):
            raise
        except ConfigError as err:
            _fail(str(err), EXIT_USAGE)
        except (ScanReadError, ScanWriteError, StageError) as err:
            _fail(str(err), EXIT_SCAN)
        except BrokenPipeError:  # output piped into `head` and closed: not an error of the scan
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            sys.exit(0)
        except MemoryError:
            _fail("out of memory (try a larger project.cell_size)", EXIT_SCAN)
        except Exception as err:  # a bug: still one line, the traceback on request
            if os.environ.get("SCANMEND_DEBUG"):
                raise
            _fail(f"internal error: {type(err).__name__}: {err} (set SCANMEND_DEBUG=1 for the traceback)",
                  EXIT_SCAN)

    return wrapper


def _progress(enabled: bool, label: str):
    if not enabled:
        return None
    return lambda msg: click.echo(f"scanmend: {label}: {msg}", err=True)


def _settings(values):
    out = {}
    for text in values:
        key, value = parse_setting(text)
        out[key] = value
    return out


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="scanmend")
def main():
    """scanmend: fill the holes of 3D scans with smooth patches that join the scan C1."""


@main.command("stages")
def stages_cmd():
    """List every registered stage with its options, defaults and help."""
    for kind in KINDS:
        for name in sorted(n for n, c in STAGES.items() if c.kind == kind):
            cls = STAGES[name]
            click.echo(f"{name}  [{kind}]  {cls.help}")
            for opt in cls.options:
                default = json.dumps(opt.default) if opt.default is not None else "none"
                click.echo(f"    {opt.name} = {default}    {opt.help}")


@main.command("validate")
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@friendly_errors
def validate_cmd(config):
    """Check CONFIG without reading any scan."""
    from .runner import resolve_pipeline

    pipe = resolve_pipeline(config)
    click.echo(f"{config}: ok ({' -> '.join(s.name for s in pipe.stages.values())})")


def _check_scan_path(path: Path, param_hint: str):
    if not path.exists():
        raise click.BadParameter(f"{path}: file not found", param_hint=param_hint)


@main.command("inspect")
@click.argument("scan", type=click.Path(path_type=Path))
@click.option("-c", "--config", type=click.Path(dir_okay=False, path_type=Path), help="TOML config")
@click.option("--json", "as_json", is_flag=True, help="print JSON instead of a table")
@click.option("--png", type=click.Path(dir_okay=False, path_type=Path), help="write a hole map PNG")
@friendly_errors
def inspect_cmd(scan, config, as_json, png):
    """Load SCAN, project it to a height field and list its holes."""
    from .runner import inspect, resolve_pipeline

    pipe = resolve_pipeline(config)
    found = inspect(scan, pipe)
    for w in found.warnings:
        click.echo(f"scanmend: warning: {w}", err=True)
    if found.sites is None:
        reasons = [h.skip_reason for h in found.holes]
    else:  # a hole with no height field is closed by 3D fairing at repair (stitch.fair), not skipped
        fair = pipe["stitch"]["fair"]
        reasons = [None if s.skip_reason is None else f"3D fairing: {s.skip_reason}"
                   if fair and s.fair_faces is not None else s.skip_reason for s in found.sites]
    rows = [dict(r, skip_reason=why) for r, why in zip(found.hole_rows(), reasons)]
    f = found.field
    if png is not None:
        from stages.export.preview import render_hole_map, render_object_preview
        from stages.load import atomic_write

        if found.sites is None:
            def draw(tmp):
                render_hole_map(tmp, f, found.holes, title=Path(scan).name)
        else:  # a frame per hole: the object in 3D, seen along the holes' frames
            def draw(tmp):
                render_object_preview(tmp, found.scan, found.scan, found.sites,
                                      mesh=None if found.scan.is_mesh else (found.scan.points, np.zeros((0, 3), int)))
        atomic_write(png, draw, protect=[scan])
    if as_json:
        click.echo(json.dumps({"input": str(scan), "points": found.scan.n_points, "frames": found.frames,
                               "cell_size": f.cell_size,
                               "grid": list(f.shape), "spacing": f.spacing, "normal": f.frame.normal.tolist(),
                               "folded_fraction": f.folded_fraction, "detection": found.detection,
                               "holes": rows}, indent=2))
        return
    if found.sites is None:
        click.echo(f"{scan}: {found.scan.n_points} points, grid {f.shape[0]}x{f.shape[1]} cells of "
                   f"{f.cell_size:.4g}, {len(rows)} hole(s)")
    else:
        click.echo(f"{scan}: {found.scan.n_points} points, a frame per hole ({found.frames['why']}), "
                   f"{len(rows)} hole(s), {found.detection['border_loops']} open border loop(s)")
    d = found.detection
    if d.get("gaps") == "sampling":  # the cell rule has no parameter but the cell size, shown above
        click.echo(f"  detection: local spacing {d['local_spacing_median']:.4g} (median), threshold "
                   f"{d['threshold_median']:.4g} from the scan, {d['false_rate']:g} false holes per point"
                   + (f", {d['below_cell']} hole(s) smaller than a cell cut in cells of {d['fine_cell']:.4g}"
                      if d["below_cell"] else ""))
    if rows:
        click.echo(f"{'id':>4} {'cells':>7} {'area':>11}  {'centroid (x, y, z)':<38} bbox min .. max")
        for r in rows:
            c = ", ".join(f"{v:.4f}" for v in r["centroid"])
            lo = ", ".join(f"{v:.3f}" for v in r["bbox"][0])
            hi = ", ".join(f"{v:.3f}" for v in r["bbox"][1])
            skip = "" if not r["skip_reason"] else f"  ({r['skip_reason']})" if r["skip_reason"].startswith(
                "3D fairing") else f"  (skip: {r['skip_reason']})"
            click.echo(f"{r['id']:>4} {r['cells']:>7} {r['area']:>11.5g}  {c:<38} ({lo}) .. ({hi}){skip}")


@main.command("repair")
@click.argument("scan", type=click.Path(path_type=Path))
@click.option("-o", "--outdir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="output folder")
@click.option("-c", "--config", type=click.Path(dir_okay=False, path_type=Path), help="TOML config")
@click.option("--method", help="fill stage to use, e.g. fill.biharmonic")
@click.option("--set", "sets", multiple=True, metavar="STAGE.KEY=VALUE", help="override an option (repeatable)")
@click.option("--format", "formats", help="mesh formats, comma-separated: ply,obj,stl,glb")
@click.option("--overwrite", is_flag=True, help="replace existing outputs")
@click.option("--quiet", "-q", is_flag=True, help="no progress on stderr")
@friendly_errors
def repair_cmd(scan, outdir, config, method, sets, formats, overwrite, quiet):
    """Repair SCAN: fill its holes and write the mesh, points, report and preview to OUTDIR."""
    from .runner import repair, resolve_pipeline

    settings = _settings(sets)
    if formats:
        settings["export.formats"] = [f.strip().lower() for f in formats.split(",") if f.strip()]
    pipe = resolve_pipeline(config, method=method, settings=settings)
    _check_scan_path(scan, "SCAN")
    if scan.suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise click.BadParameter(f"{scan}: unsupported extension '{scan.suffix}' (supported: "
                                 f"{', '.join(SUPPORTED_EXTENSIONS)})", param_hint="SCAN")
    if outdir.exists() and not outdir.is_dir():
        raise click.BadParameter(f"{outdir} is not a directory", param_hint="'-o' / '--outdir'")
    targets = pipe["export"].outputs(outdir, scan.stem, scan.suffix.lower().lstrip("."))
    existing = [t for t in targets if t.exists()]
    if existing and not overwrite:
        raise click.BadParameter(f"{existing[0]} exists (use --overwrite to replace it)",
                                 param_hint="'-o' / '--outdir'")
    show = not quiet and sys.stderr.isatty()
    result = repair(scan, pipe, outdir=outdir, progress=_progress(show, scan.name))
    r = result.report
    counts = {s: sum(h["status"] == s for h in r["holes"]) for s in ("filled", "fallback", "failed", "skipped")}
    for w in r["warnings"]:
        click.echo(f"scanmend: warning: {w}", err=True)
    click.echo(f"{scan}: {len(r['holes'])} hole(s): {counts['filled']} filled, {counts['fallback']} fallback, "
               f"{counts['failed']} failed, {counts['skipped']} skipped; +{r['points_added']} points; "
               f"{r['timings']['total']:.2f} s -> {outdir}")
    if counts["failed"]:
        sys.exit(EXIT_SCAN)


@main.command("batch")
@click.argument("input_dir", type=click.Path(path_type=Path))
@click.option("-o", "--outdir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="output folder (INPUT_DIR's structure is mirrored under it)")
@click.option("-c", "--config", type=click.Path(dir_okay=False, path_type=Path), help="TOML config")
@click.option("--glob", "pattern", metavar="PATTERN",
              help="file names to take (case-insensitive); default: every extension load supports")
@click.option("--recursive", "-r", is_flag=True, help="also scans in subfolders")
@click.option("--workers", "-j", type=int, help="local worker processes (default: number of cores)")
@click.option("--scheduler", metavar="ADDRESS", help="dask scheduler tcp://HOST:PORT, or 'local' (default)")
@click.option("--resume", is_flag=True, help="skip scans already repaired with this config (manifest.jsonl)")
@click.option("--fail-fast", is_flag=True, help="stop at the first scan that fails")
@click.option("--overwrite", is_flag=True, help="redo every scan, replacing existing outputs")
@friendly_errors
def batch_cmd(input_dir, outdir, config, pattern, recursive, workers, scheduler, resume, fail_fast, overwrite):
    """Repair every scan in INPUT_DIR into OUTDIR, in parallel, with a manifest and an index.html."""
    from .batch import run_batch

    result = run_batch(input_dir, outdir, config=config, pattern=pattern, recursive=recursive, workers=workers,
                       scheduler=scheduler, resume=resume, fail_fast=fail_fast, overwrite=overwrite)
    sys.exit(result.exit_code)


if __name__ == "__main__":  # pragma: no cover
    main()
