"""``scanmend batch``: mirroring, bad scans, --fail-fast, the manifest, --resume, kill -9 of a running batch,
a worker killed mid-batch, config errors and index.html. Runs on a real dask LocalCluster of worker processes
(one, shared by the module, so workers are warm), plus a few batches that start their own local cluster."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest
from click.testing import CliRunner

from pipeline import batch
from pipeline.cli import main
from pipeline.runner import resolve_pipeline
from stages.load import read_scan, write_points_ply
from tests.conftest import REPO, dome, make_scan, sha256

SCANMEND = Path(sys.executable).parent / "scanmend"
FAST = REPO / "configs" / "fast.toml"  # no preview: the quickest config
HOLES = [(0.3, 0.3, 0.07), (0.55, 0.5, 0.05)]


def write_scan(path, seed=0, n=80):
    """A small dome scan (6400 points before the two disc holes are cut)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_points_ply(path, make_scan(dome, HOLES, n=n, spacing=0.01, seed=seed).points)


def write_bad(path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("ply\nthis is not a header\n")
    return path


@pytest.fixture(scope="module")
def scheduler():
    """The address of a LocalCluster of 2 single-threaded worker processes, shared by the module."""
    with batch.dask_client(None, 2) as client:
        yield client.scheduler.address


def cli(*args, scheduler=None):
    args = [str(a) for a in args] + (["--scheduler", scheduler] if scheduler else [])
    return CliRunner().invoke(main, args, catch_exceptions=False)


def check_outputs(outdir, rel_outputs):
    """Every output is complete: meshes and points load, the report parses, the preview is a PNG."""
    for rel in rel_outputs:
        p = Path(outdir) / rel
        if p.name.endswith(".report.json"):
            json.loads(p.read_text())
        elif p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", p
        else:
            assert read_scan(p).n_points > 0, p


def no_temp_files(outdir):
    return [p for p in Path(outdir).rglob(".*") if p.is_file()]


def test_find_scans_glob_recursive_and_stems(tmp_path):
    for name in ("a.ply", "B.PLY", "c.xyz", "notes.txt", ".a.ply.x.tmp.ply", "sub/d.ply", "out/e.ply"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x")
    names = lambda ps: [p.relative_to(tmp_path).as_posix() for p in ps]  # noqa: E731
    assert names(batch.find_scans(tmp_path)) == ["B.PLY", "a.ply", "c.xyz"]
    assert names(batch.find_scans(tmp_path, recursive=True, exclude=[tmp_path / "out"])) == \
        ["B.PLY", "a.ply", "c.xyz", "sub/d.ply"]
    assert names(batch.find_scans(tmp_path, "*.ply", recursive=True)) == ["B.PLY", "a.ply", "out/e.ply",
                                                                           "sub/d.ply"]
    assert names(batch.find_scans(tmp_path, "sub/*", recursive=True)) == ["sub/d.ply"]
    (tmp_path / "a.xyz").write_text("x")
    jobs = batch.plan_jobs(batch.find_scans(tmp_path), tmp_path, tmp_path / "o", resolve_pipeline(None))
    assert [j.stem for j in jobs] == ["B", "a_ply", "a_xyz", "c"]
    assert len({t for j in jobs for t in j.targets}) == sum(len(j.targets) for j in jobs)


def test_mirror_bad_scan_summary_manifest(tmp_path, scheduler):
    src, out = tmp_path / "in", tmp_path / "out"
    write_scan(src / "a.ply", 0)
    write_scan(src / "sub" / "b.ply", 1)
    write_scan(src / "sub" / "deep" / "c.PLY", 2)
    write_bad(src / "sub" / "bad.ply")
    (src / "notes.txt").write_text("not a scan")
    res = cli("batch", src, "-o", out, "--recursive", scheduler=scheduler)
    assert res.exit_code == 1, res.output
    assert res.stdout.strip().splitlines()[-1] == "3 repaired, 1 failed, 0 skipped"
    errors = [l for l in res.stderr.splitlines() if "error" in l]
    assert errors == ["scanmend: error: sub/bad.ply: bad PLY header (line 2, 'this is not a header': expected one "
                      "of {format, comment, obj_info})"]
    assert "Traceback" not in res.output
    # stderr is not a terminal: one log line per scan
    assert sorted(l.split("] ")[1].split(":")[0] for l in res.stderr.splitlines() if ": repaired: " in l) == \
        ["a.ply", "sub/b.ply", "sub/deep/c.PLY"]
    table = res.stdout.splitlines()
    assert table[0].split() == ["scan", "holes", "filled", "fallbacks", "seconds", "status"]
    assert any(l.split()[:4] == ["sub/deep/c.PLY", "2", "2", "0"] and l.split()[-1] == "repaired" for l in table)
    for stem in ("a", "sub/b", "sub/deep/c"):
        for suffix in (".mesh.ply", ".points.ply", ".report.json", ".preview.png"):
            assert (out / f"{stem}{suffix}").is_file(), stem + suffix
    assert not (out / "notes.txt").exists() and not list(out.rglob("bad.*"))
    lines = (out / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == 4
    entries = {e["input"]: e for e in map(json.loads, lines)}
    chash = batch.config_hash(resolve_pipeline(None))
    for rel, e in entries.items():
        assert e["sha256"] == sha256(src / rel) and e["size"] == (src / rel).stat().st_size
        assert e["config_hash"] == chash and e["path"] == str((src / rel).resolve())
        assert e["seconds"] >= 0
    bad = entries["sub/bad.ply"]
    assert bad["status"] == "failed" and "bad PLY header" in bad["error"] and bad["outputs"] == []
    good = entries["sub/deep/c.PLY"]
    assert good["status"] == "repaired" and good["error"] is None and good["holes"] == good["filled"] == 2
    assert sorted(good["outputs"]) == sorted(f"sub/deep/c{s}" for s in (".mesh.ply", ".points.ply",
                                                                         ".report.json", ".preview.png"))
    assert good["output_sizes"] == [(out / o).stat().st_size for o in good["outputs"]]
    check_outputs(out, [o for e in entries.values() for o in e["outputs"]])
    # without --recursive only the top folder is taken
    res = cli("batch", src, "-o", tmp_path / "flat", scheduler=scheduler)
    assert res.exit_code == 0 and res.stdout.strip().endswith("1 repaired, 0 failed, 0 skipped")


def test_fail_fast(tmp_path, scheduler):
    src, out = tmp_path / "in", tmp_path / "out"
    write_bad(src / "a_bad.ply").open("a").write("x" * 1_000_000)  # the largest file: it starts first
    for i in range(4):
        write_scan(src / f"s{i}.ply", i)
    res = cli("batch", src, "-o", out, "--fail-fast", scheduler=scheduler)
    assert res.exit_code == 1
    assert "a_bad.ply: bad PLY header" in res.stderr and "--fail-fast" in res.stderr
    repaired, failed, skipped = (int(w) for w in res.stdout.split()[-6::2])
    assert failed == 1 and skipped == 0 and repaired <= 1  # at most the one that ran beside the bad scan
    entries = batch.read_manifest(out / "manifest.jsonl")
    assert entries[0]["input"] == "a_bad.ply" and len(entries) == 1 + repaired


def test_the_largest_scans_start_first(tmp_path, scheduler):
    # one worker: the manifest's order is the start order, largest file first, equal sizes in path order
    src, out = tmp_path / "in", tmp_path / "out"
    for name, n in (("a.ply", 40), ("b.ply", 80), ("c.ply", 60), ("d.ply", 60)):
        write_scan(src / name, 0, n=n)
    res = cli("batch", src, "-o", out, "--workers", "1", "-c", FAST, scheduler="local")
    assert res.exit_code == 0, res.stderr
    assert [e["input"] for e in batch.read_manifest(out / "manifest.jsonl")] == ["b.ply", "c.ply", "d.ply", "a.ply"]


def test_resume_refuse_and_rerun_on_change(tmp_path, scheduler):
    src, out = tmp_path / "in", tmp_path / "out"
    for i in range(3):
        write_scan(src / f"s{i}.ply", i)
    fast = FAST
    assert cli("batch", src, "-o", out, "-c", fast, scheduler=scheduler).exit_code == 0
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.name != "manifest.jsonl"}
    again = cli("batch", src, "-o", out, "-c", fast, scheduler=scheduler)
    assert again.exit_code == 2 and "exists" in again.stderr and "--resume" in again.stderr
    assert cli("batch", src, "-o", out, "--resume", "--overwrite", "-c", fast, scheduler=scheduler).exit_code == 2
    # a torn last line (a kill in the middle of the append) is tolerated and cut off
    with open(out / "manifest.jsonl", "ab") as f:
        f.write(b'{"input": "s0.ply", "sta')
    res = cli("batch", src, "-o", out, "--resume", "-c", fast, scheduler=scheduler)
    assert res.exit_code == 0 and res.stdout.strip().endswith("0 repaired, 0 failed, 3 skipped")
    lines = (out / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == 6 and all(json.loads(l) for l in lines)
    assert [json.loads(l)["status"] for l in lines[3:]] == ["skipped"] * 3
    assert all(p.stat().st_mtime_ns == t for p, t in before.items() if p.name != "index.html")
    # a changed input is redone, the others are skipped
    write_scan(src / "s1.ply", 9)
    res = cli("batch", src, "-o", out, "--resume", "-c", fast, scheduler=scheduler)
    assert res.stdout.strip().endswith("1 repaired, 0 failed, 2 skipped")
    # an output gone (or replaced) is redone
    (out / "s2.points.ply").unlink()
    res = cli("batch", src, "-o", out, "--resume", "-c", fast, scheduler=scheduler)
    assert res.stdout.strip().endswith("1 repaired, 0 failed, 2 skipped")
    # another config: everything is redone
    cfg = tmp_path / "ring4.toml"
    cfg.write_text(fast.read_text().replace("ring_width = 3", "ring_width = 4"))
    assert "ring_width = 4" in cfg.read_text()
    res = cli("batch", src, "-o", out, "--resume", "-c", cfg, scheduler=scheduler)
    assert res.stdout.strip().endswith("3 repaired, 0 failed, 0 skipped")
    last = batch.latest_entries(out / "manifest.jsonl")
    assert {e["config_hash"] for e in last.values()} == {batch.config_hash(resolve_pipeline(cfg))}
    # --overwrite redoes all
    res = cli("batch", src, "-o", out, "--overwrite", "-c", cfg, scheduler=scheduler)
    assert res.stdout.strip().endswith("3 repaired, 0 failed, 0 skipped")


def test_config_and_usage_errors(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    write_scan(src / "a.ply")
    bad = tmp_path / "bad.toml"
    bad.write_text('[[stage]]\ntype = "detect"\nring_widht = 4\n')
    for res in (cli("batch", src, "-o", out, "-c", bad), cli("validate", bad)):
        assert res.exit_code == 2
        lines = [l for l in res.stderr.splitlines() if l.strip()]
        assert len(lines) == 1, res.stderr
        assert str(bad) in lines[0] and "detect" in lines[0] and "'ring_widht'" in lines[0]
        assert "ring_width" in lines[0]  # did you mean
    assert not out.exists()  # the config is checked before anything else
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('[[stage]]\ntype = "fill.biharmonik"\n')
    res = cli("batch", src, "-o", out, "-c", unknown)
    assert res.exit_code == 2 and "fill.biharmonik" in res.stderr and "fill.biharmonic" in res.stderr
    assert cli("batch", tmp_path / "nowhere", "-o", out).exit_code == 2
    assert cli("batch", src, "-o", src).exit_code == 2
    res = cli("batch", src, "-o", out, "--glob", "*.las")
    assert res.exit_code == 2 and "no scans" in res.stderr
    assert not out.exists()


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.imgs, self.ids, self.rows = [], [], set(), 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "a" and a.get("href"):
            self.links.append(a["href"])
        if tag == "img":
            self.imgs.append(a["src"])
        if tag == "tr":
            self.rows += 1


def test_index_html_links(tmp_path, scheduler):
    src, out = tmp_path / "in", tmp_path / "out"
    write_scan(src / "a b.ply", 0)  # a space: links must be quoted
    write_scan(src / "sub" / "c.ply", 1)
    write_bad(src / "zbad.ply")
    cli("batch", src, "-o", out, "--recursive", scheduler=scheduler)
    page = (out / "index.html").read_text()
    assert "http://" not in page and "https://" not in page and "<script" not in page  # self-contained
    p = _Links()
    p.feed(page)
    for link in p.links + p.imgs:
        if link.startswith("#"):
            assert unquote(link[1:]) in {unquote(i) for i in p.ids}, link
        else:
            assert (out / unquote(link)).is_file(), link
    assert sorted(unquote(i) for i in p.imgs) == ["a b.preview.png", "sub/c.preview.png"]
    assert "manifest.jsonl" in p.links and "sub/c.report.json" in p.links
    assert "bad PLY header" in page
    holes = sum(len(json.loads((out / r).read_text())["holes"]) for r in ("a b.report.json", "sub/c.report.json"))
    assert p.rows == 1 + 3 + 2 + holes  # summary header + 3 scans, one header per hole table, holes


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed (make test installs it)")
def test_index_html_renders_in_chromium(tmp_path, scheduler):
    """The page as a browser shows it: the preview image is loaded and drawn (its viridis pixels are on the
    screenshot; a broken <img> would leave the page grey and white) and the summary is there."""
    from PIL import Image
    import numpy as np

    src, out = tmp_path / "in", tmp_path / "out"
    write_scan(src / "a.ply")
    cli("batch", src, "-o", out, scheduler=scheduler)  # the default config: with preview
    png = tmp_path / "page.png"
    subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                    "--no-first-run", f"--screenshot={png}", "--window-size=1000,1200",
                    (out / "index.html").as_uri()], capture_output=True, timeout=60)
    shot = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert shot.shape == (1200, 1000, 3)
    chroma = shot.max(axis=2) - shot.min(axis=2)  # the page's own colours are greys and pale badges
    strong = chroma > 80
    # two height maps of about 260 x 260 px (0.11 of the page; measured 0.044 of it strongly coloured, viridis'
    # middle is dull); with the <img> broken (index.html copied alone) the fraction is 0
    assert strong.mean() > 0.02, strong.mean()
    rows = np.flatnonzero(strong.mean(axis=1) > 0.2)
    assert rows.size > 100 and rows.min() > 250  # the image rows, below the summary table


def test_kill9_at_random_moments_then_resume(tmp_path, scheduler):
    """kill -9 of the whole batch (client and its workers) at a random moment, three times; --resume then
    finishes with every output readable and the manifest consistent with the files."""
    src = tmp_path / "in"
    for i in range(4):
        write_scan(src / ("sub" if i % 2 else "") / f"s{i}.ply", i, n=140)  # ~19k points: longer writes
    rng = random.Random(20261212)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    for rep in range(3):
        out = tmp_path / f"out{rep}"
        proc = subprocess.Popen([str(SCANMEND), "batch", str(src), "-o", str(out), "--recursive", "--workers", "2",
                                 "-c", str(FAST)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                env=env, cwd=tmp_path)
        # a random moment after a point of the run, whatever the machine's load: the start (the kill lands in the
        # cluster start-up or the worker imports), the first output file (in the middle of writing outputs), the
        # first report (some scans done, others being written)
        wait_for = [None, "*.ply", "*.report.json"][rep]
        deadline = time.monotonic() + 60
        while wait_for and not (out.is_dir() and any(out.rglob(wait_for))) and time.monotonic() < deadline:
            time.sleep(0.02)
        delay = [rng.uniform(0.5, 4.0), rng.uniform(0.0, 0.15), rng.uniform(0.0, 1.0)][rep]
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        left = len(no_temp_files(out)) if out.exists() else 0  # temporary files of writes cut short
        done = len(batch.latest_entries(out / "manifest.jsonl"))
        res = cli("batch", src, "-o", out, "--recursive", "--resume", "-c", FAST, scheduler=scheduler)
        assert res.exit_code == 0, (delay, res.output)
        repaired, failed, skipped = (int(w) for w in res.stdout.split()[-6::2])
        print(f"rep {rep}: killed after {delay:.2f} s with {done} scan(s) done and {left} temporary file(s); "
              f"resume: {repaired} repaired, {skipped} skipped")
        assert skipped == done
        assert repaired + skipped == 4 and failed == 0
        last = batch.latest_entries(out / "manifest.jsonl")
        assert sorted(last) == ["s0.ply", "s2.ply", "sub/s1.ply", "sub/s3.ply"]
        for rel, e in last.items():
            assert e["status"] in ("repaired", "skipped") and e["sha256"] == sha256(src / rel)
            assert e["output_sizes"] == [(out / o).stat().st_size for o in e["outputs"]]
            check_outputs(out, e["outputs"])
        assert not no_temp_files(out), no_temp_files(out)
        assert (out / "index.html").is_file()


def test_worker_killed_mid_batch(tmp_path, scheduler):
    """A worker process is killed (SIGKILL) while it repairs a scan: the batch ends, without hanging, with that
    scan repaired (dask reruns it on another worker) or reported as failed."""
    import psutil
    from distributed import Client

    src, out = tmp_path / "in", tmp_path / "out"
    for i in range(4):
        write_scan(src / f"s{i}.ply", i, n=110)
    box = {}

    def run():
        box["res"] = batch.run_batch(src, out, config=FAST, scheduler=scheduler, echo=lambda *a, **k: None)

    thread = threading.Thread(target=run, daemon=True)
    with Client(scheduler, timeout="10s") as client:
        thread.start()
        killed = None
        deadline = time.monotonic() + 60
        while killed is None and time.monotonic() < deadline:
            for addr, keys in client.processing().items():
                if any(str(k).startswith("scanmend-") for k in keys):
                    pid = client.run(os.getpid, workers=[addr])[addr]
                    psutil.Process(pid).kill()
                    killed = addr
                    break
            time.sleep(0.05)
        assert killed is not None
        thread.join(timeout=120)
        assert not thread.is_alive(), "batch hung after a worker was killed"
    res = box["res"]
    statuses = [e["status"] for e in res.entries.values()]
    print(f"killed {killed}: {statuses}")
    assert len(statuses) == 4 and set(statuses) <= {"repaired", "failed"}
    for e in res.entries.values():
        if e["status"] == "failed":
            assert "worker died" in e["error"]
        else:
            check_outputs(out, e["outputs"])
    assert res.exit_code == (1 if "failed" in statuses else 0)
