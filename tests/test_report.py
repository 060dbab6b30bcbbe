"""Report generator: builds from a real (tiny) run, escapes config strings, caches figures,
and renders in a real headless Chromium."""

from __future__ import annotations

import json
import os
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from bullet_transfer.config import load_config, with_overrides
from bullet_transfer.pipeline.estimator import run_estimator
from bullet_transfer.pipeline.evaluate import run_evaluation
from bullet_transfer.pipeline.identify import run_identification
from bullet_transfer.pipeline.transfer import run_transfer
from bullet_transfer.pipeline.pretrain import pretrain_run
from bullet_transfer.pipeline.artifacts import load_seed
from bullet_transfer.pipeline.provenance import provenance
from bullet_transfer.report.build import FIGURES, build_report
from bullet_transfer.report.figure_cache import ENV as FIGURE_CACHE_ENV

EVIL = "<script>alert(1)</script>"
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


def transfer_map_doc(cfg, success) -> str:
    """A transfer map file as the stage writes it (checked on read: pipeline/validate_run.py)."""
    return json.dumps({"xs": [0.0, 0.5], "ys": [0.0], "success": success, "trained_task_success": success,
                       "transfer_env_steps": [[5120, 5120]], "provenance": provenance(cfg, 0)})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """One seed of the smoke config, whose name carries an HTML-injection attempt, with every
    stage the report reads (transfer, evaluation, identification) and the optional artifacts."""
    cfg = with_overrides(load_config("smoke"), {"name": f"smoke {EVIL}", "evaluation.episodes_per_cell": 16})
    root = tmp_path_factory.mktemp("report_run")
    sd = root / "seed_0"
    pretrain_run(cfg, sd, 0, progress=False)
    run_estimator(sd)
    run_transfer(sd)
    run_evaluation(sd)
    run_identification(sd, comparisons=True)  # as with --baselines: every identifier's curve
    # Optional run-level artifacts, with hostile strings in their names too.
    (root / "baselines").mkdir()
    (root / "baselines" / "summary.json").write_text(json.dumps({"baselines": [
        {"name": f"scratch {EVIL}", "success": [0.5, 0.25], "low": [0.4, 0.1], "high": [0.6, 0.4],
         "env_steps": 1000, "note": "a & b"}], "provenance": provenance(cfg, 0)}))
    (root / "transfer_map").mkdir()
    (root / "transfer_map" / "summary.json").write_text(transfer_map_doc(cfg, [[1.0, 0.5]]))
    (root / "run.json").write_text(json.dumps({"config_hash": cfg.hash(),  # validated on read (pipeline/validate.py)
                                               "stages": {"pretrain": {"seconds": 12.5}, EVIL: {"seconds": 1.0}}}))
    with pytest.MonkeyPatch.context() as mp:  # every figure drawn here, none copied from the session's cache
        mp.delenv(FIGURE_CACHE_ENV, raising=False)
        build_report(root)
    return root


@pytest.fixture
def no_figure_cache(monkeypatch):
    monkeypatch.delenv(FIGURE_CACHE_ENV, raising=False)


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.links = [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src"))
        elif tag == "a" and a.get("href"):
            self.links.append(a["href"])


def _refs(index: Path) -> _Refs:
    p = _Refs()
    p.feed(index.read_text(encoding="utf-8"))
    return p


def test_report_builds_and_references_existing_pngs(run_dir):
    index = run_dir / "index.html"
    assert index.is_file()
    refs = _refs(index)
    assert refs.imgs, "no figures on the page"
    for src in refs.imgs:
        assert src.startswith("figures/") and src.endswith((".png", ".gif")) and "://" not in src
        assert (run_dir / src).is_file(), src
        magic = b"GIF89a" if src.endswith(".gif") else b"\x89PNG\r\n\x1a\n"
        assert (run_dir / src).read_bytes()[:len(magic)] == magic
    for href in refs.links:
        assert (run_dir / href).is_file(), href
    # Everything whose inputs exist in this run is drawn, optional sections included.
    # every figure (the paper-mode transfer map only beside another adapter's map: not here)
    assert {Path(s).name for s in refs.imgs} == set(FIGURES) - {"transfer_map_paper.png", "transfer_map_finetune.png"}
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["claims"] and all("passed" in c for c in summary["claims"])
    csv_lines = (run_dir / "summary.csv").read_text().strip().splitlines()
    assert csv_lines[0].startswith("stage,hardware,task_id")
    stages = [line.split(",")[0] for line in csv_lines[1:]]
    # pretrain 2x2 + the transfer profile x 2 tasks, then 4 identifier rows (q_pooling, cem, online and
    # its carried-over episode) x 2 tasks
    assert stages == ["pretrain"] * 4 + ["transfer"] * 2 + ["identification"] * 8
    text = index.read_text()
    assert "PASS" in text or "FAIL" in text
    assert "not run" not in text  # every optional artifact is present in this run
    assert "http://" not in text and "https://" not in text and "<script" not in text.lower()


def test_rollout_animation_has_a_frame_per_step_of_each_new_profile(run_dir):
    """The report's GIF: rendered by PyBullet from the transferred embedding, one panel per new
    profile, one frame per control step (start included), the robots moving."""
    from PIL import Image, ImageSequence

    from bullet_transfer.report.animation import GAP, PANEL

    gif = run_dir / "figures" / "rollouts_new_hardware.gif"
    smoke = load_config("smoke")
    with Image.open(gif) as im:
        assert im.info["loop"] == 0 and im.info["duration"] == 100  # control_dt 0.1 s per frame
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]  # every frame decodes
    assert len(frames) == smoke.tasks[0].episode_length + 1 == 13
    n = len(smoke.new_hardware)  # panels side by side, GAP pixels apart
    assert frames[0].shape[1] == PANEL * n + GAP * (n - 1) and frames[0].shape[0] > PANEL
    assert not np.array_equal(frames[0], frames[-1]) and not np.array_equal(frames[5], frames[6])


def test_summary_links_the_optional_artifacts_and_fits_its_schema(run_dir):
    """Baselines and the transfer map, present in this run, are linked from summary.json by
    their documented keys; the transfer map's paper-mode file is not (not written here)."""
    from bullet_transfer.report.schema import validate_summary

    summary = json.loads((run_dir / "summary.json").read_text())
    validate_summary(summary)
    assert summary["links"]["baselines"] == "baselines/summary.json"
    assert summary["links"]["transfer_map"] == "transfer_map/summary.json"
    assert "transfer_map_paper" not in summary["links"] and "runs" not in summary["links"]


def test_fine_tuning_map_is_linked_when_written(run_dir, tmp_path):
    from bullet_transfer.report.collect import collect
    from bullet_transfer.report.summary import summary_links

    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    shutil.copy(copy / "transfer_map" / "summary.json", copy / "transfer_map" / "finetune.json")
    assert summary_links(collect(copy))["transfer_map_finetune"] == "transfer_map/finetune.json"


def test_config_strings_are_escaped(run_dir):
    text = (run_dir / "index.html").read_text()
    assert "<script>" not in text
    assert html_escaped(EVIL) in text
    assert "a &amp; b" in text


def html_escaped(s: str) -> str:
    import html

    return html.escape(s, quote=True)


def test_missing_optional_artifacts_say_not_run(run_dir, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    for p in ("baselines", "transfer_map"):
        shutil.rmtree(copy / p)
    (copy / "run.json").unlink()
    build_report(copy)
    text = (copy / "index.html").read_text()
    assert len(re.findall(r"not run", text)) >= 3
    assert not (_names := {Path(s).name for s in _refs(copy / "index.html").imgs}) & {"baselines.png",
                                                                                       "transfer_map.png"}, _names


def test_rebuild_with_unchanged_inputs_rewrites_no_png(run_dir):
    pngs = sorted((run_dir / "figures").glob("*.png"))
    assert pngs
    before = {p.name: p.stat().st_mtime_ns for p in pngs}
    build_report(run_dir)
    after = {p.name: p.stat().st_mtime_ns for p in sorted((run_dir / "figures").glob("*.png"))}
    assert after == before


def test_changed_input_rerenders_only_that_figure(run_dir, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    before = {p.name: p.stat().st_mtime_ns for p in (copy / "figures").glob("*.png")}
    (copy / "transfer_map" / "summary.json").write_text(transfer_map_doc(load_seed(copy / "seed_0")[1],
                                                                            [[0.25, 0.75]]))
    build_report(copy)
    after = {p.name: p.stat().st_mtime_ns for p in (copy / "figures").glob("*.png")}
    changed = {n for n in after if after[n] != before.get(n)}
    assert changed == {"transfer_map.png"}


def test_figures_reused_from_another_report_only_when_inputs_match(run_dir, tmp_path, no_figure_cache):
    from bullet_transfer.report import build as B

    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    shutil.rmtree(copy / "figures")
    (copy / "transfer_map" / "summary.json").write_text(transfer_map_doc(load_seed(copy / "seed_0")[1],
                                                                            [[0.25, 0.75]]))
    d = B.collect(copy)
    present, drawn = B.render_figures(copy, d, reuse_from=[run_dir])
    assert drawn == ["transfer_map.png"]  # its input differs from run_dir's; every other one is copied
    for name in set(present) - {"transfer_map.png"}:
        assert (copy / "figures" / name).read_bytes() == (run_dir / "figures" / name).read_bytes()
    # A figure whose hash matches but whose file is gone is drawn, not copied from nowhere.
    shutil.rmtree(copy / "figures")
    png = run_dir / "figures" / "fig3_task_embedding.png"
    png.rename(tmp_path / "moved.png")
    try:
        _, drawn = B.render_figures(copy, d, reuse_from=[run_dir])
    finally:
        (tmp_path / "moved.png").rename(png)
    assert set(drawn) == {"transfer_map.png", "fig3_task_embedding.png"}


def test_with_the_helper_up_its_first_figure_is_drawn_there_byte_for_byte(run_dir, tmp_path, no_figure_cache,
                                                                        monkeypatch):
    """In a run the helper process is up (core/processes.py): it draws Fig. 2 while this process
    draws the rest; every file is the one a report drawn here alone writes."""
    from bullet_transfer.core.processes import helper_pool, stop_helper
    from bullet_transfer.report import build as B

    sent = []
    draw_aside = B._draw_aside
    monkeypatch.setattr(B, "_draw_aside", lambda *a: sent.append(draw_aside(*a)) or sent[-1])
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    shutil.rmtree(copy / "figures")
    helper_pool(1)
    try:
        present, drawn = B.render_figures(copy, B.collect(copy))
    finally:
        stop_helper()
    assert drawn == present and present[0] == "fig2_pretrain_trajectories.png"
    assert len(sent) == 1 and sent[0] is not None and sent[0].done()
    for name in present:
        assert (copy / "figures" / name).read_bytes() == (run_dir / "figures" / name).read_bytes(), name


def test_the_figure_cache_gives_a_second_folder_every_figure_drawn_for_the_same_inputs(run_dir, tmp_path,
                                                                                     monkeypatch):
    from bullet_transfer.report import build as B

    monkeypatch.setenv(FIGURE_CACHE_ENV, str(tmp_path / "cache"))
    first, second = tmp_path / "first", tmp_path / "second"
    for folder in (first, second):
        shutil.copytree(run_dir, folder)
        shutil.rmtree(folder / "figures")
    d = B.collect(first)
    present, drawn = B.render_figures(first, d)
    assert drawn == present and len(list((tmp_path / "cache").iterdir())) == len(present)
    present, drawn = B.render_figures(second, B.collect(second))
    assert drawn == []  # every one copied from the cache
    for name in present:
        assert (second / "figures" / name).read_bytes() == (first / "figures" / name).read_bytes()
    # An entry that does not decode is not used: that figure is drawn again, and the entry rewritten.
    entry = next(p for p in (tmp_path / "cache").iterdir() if p.name.endswith("fig3_task_embedding.png"))
    entry.write_bytes(entry.read_bytes()[:100])
    shutil.rmtree(second / "figures")
    _, drawn = B.render_figures(second, B.collect(second))
    assert drawn == ["fig3_task_embedding.png"]
    assert entry.read_bytes() == (first / "figures" / "fig3_task_embedding.png").read_bytes()


def test_a_figure_cache_that_cannot_be_used_costs_a_line_never_the_report(run_dir, tmp_path, monkeypatch, capsys):
    not_a_folder = tmp_path / "cache"
    not_a_folder.write_text("a file, not a folder")
    monkeypatch.setenv(FIGURE_CACHE_ENV, str(not_a_folder))
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    shutil.rmtree(copy / "figures")
    build_report(copy)
    err = capsys.readouterr().err
    assert err.count("figure cache") == 1 and str(not_a_folder) in err and "Traceback" not in err
    assert not_a_folder.read_text() == "a file, not a folder"
    for name in (run_dir / "figures").iterdir():
        if not name.name.startswith("."):
            assert (copy / "figures" / name.name).read_bytes() == name.read_bytes()


def _browser_available() -> bool:
    return os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)


@pytest.mark.skipif(not _browser_available() and not os.environ.get("CI"),
                    reason="chromium/chromedriver not installed (required when CI is set)")
def test_page_renders_in_headless_chromium(run_dir, tmp_path):
    if not os.environ.get("CI"):
        pytest.importorskip("selenium")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--no-first-run", "--window-size=1280,2000", f"--user-data-dir={tmp_path / 'profile'}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        driver.set_page_load_timeout(60)
        driver.get((run_dir / "index.html").resolve().as_uri())
        assert driver.title.startswith("bullet-transfer report")
        assert EVIL in driver.title  # escaped in the source, shown literally by the browser
        imgs = driver.find_elements("tag name", "img")
        assert len(imgs) == len(FIGURES) - 2  # all but the paper-mode and fine-tuning maps (not written here)
        for img in imgs:
            ok = driver.execute_script("return arguments[0].complete && arguments[0].naturalWidth > 0;", img)
            assert ok, img.get_attribute("src")
        assert any(img.get_attribute("src").endswith("/rollouts_new_hardware.gif") for img in imgs)  # it loaded
        # An injected <script> would have run; nothing may have created an alert.
        assert driver.execute_script("return document.getElementsByTagName('script').length;") == 0
        severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        assert not severe, severe
        shot = tmp_path / "report.png"
        assert driver.save_screenshot(str(shot))
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        driver.quit()


def test_summary_has_every_new_profile_equal_to_its_claims(tmp_path):
    """Two more new profiles (transfer.also_hardware): summary.json and summary.csv hold the cells
    of all three, with the numbers the claims report."""
    import csv

    from bullet_transfer.run.runner import Runner

    base = load_config("smoke")
    extra = [{"name": n, "drive": "holonomic", "sensor": {"bias": list(b), "covariance": [[0.05, 0.0], [0.0, 0.05]]}}
             for n, b in (("new_b", (0.3, 0.0)), ("new_c", (0.9, 0.1)))]
    data = base.to_dict()
    data["hardware"] = list(data["hardware"]) + extra
    data["transfer"]["also_hardware"] = ["new_b", "new_c"]
    data["evaluation"]["episodes_per_cell"] = 8
    from bullet_transfer.config import config_from_dict

    cfg = config_from_dict(data, "smoke + two new profiles")
    Runner(cfg, tmp_path, seeds=(0,), progress=False).run()
    summary = json.loads((tmp_path / "summary.json").read_text())
    with open(tmp_path / "summary.csv", newline="") as fh:
        csv_rows = list(csv.DictReader(fh))
    for rows in (summary["cells"], csv_rows):
        transfer = [r for r in rows if r["stage"] == "transfer"]
        assert {r["hardware"] for r in transfer} == {"new", "new_b", "new_c"}
        cells = [r for r in rows if r["stage"] in ("pretrain", "transfer")]
        assert len(cells) == 4 + 3 * 2  # 2 x 2 pretraining cells, 3 new profiles x 2 tasks
    claims = {c["claim"]: c["value"] for c in summary["claims"]}
    for r in summary["cells"]:
        if r["stage"] == "transfer" and not r["trained"]:
            assert claims[f"task {r['task_id']} solved zero-shot under {r['hardware']}"] == r["success"]
    # Every new profile's transfer section, its cost and nearest pretrained profile per row.
    assert set(summary["transfer_profiles"]) == {"new", "new_b", "new_c"}
    for r in summary["cells"]:
        if r["stage"] == "transfer":
            sec = summary["transfer_profiles"][r["hardware"]]
            assert r["transfer_env_steps"] == sec["env_steps"][0] > 0
            assert r["nearest_pretrained"] == sec["nearest"][0]
        elif r["stage"] == "pretrain":
            assert r["transfer_env_steps"] is None and r["nearest_pretrained"] is None
    from bullet_transfer.report.schema import validate_summary
    validate_summary(summary)


def test_success_claims_are_judged_at_the_claim_target():
    """evaluation.claim_target moves the bar of every success claim (pretraining, transfer,
    online identification) and of nothing else; unset, the bar is learner.success_target."""
    from bullet_transfer.analysis.claims import pretrain_claim, transfer_claims
    from bullet_transfer.analysis.identification import IdentificationResult, identification_claims
    from bullet_transfer.analysis.results import CellMatrix, TransferSection

    section = TransferSection(hardware="new", trained_task=0, success=CellMatrix([[0.97], [0.92]], [[0.95], [0.9]],
                                                                                   [[0.98], [0.94]]),
                              per_seed=[[0.97, 0.92]], final_distance_mean=[0.2, 0.3], env_steps=[1000],
                              distance_to_pretrained=[{"clean": 0.1}], nearest=["clean"])
    ident = IdentificationResult(method="online", hardware="new", tasks=[0, 1], success=[0.96, 0.93],
                                 low=[0.94, 0.91], high=[0.97, 0.95], episodes=100, env_steps=[40],
                                 episode_measured=True, carried=False)
    for target, zero_shot_passes in ((None, True), (0.95, False), (0.9, True)):
        cfg = with_overrides(load_config("smoke"), {"learner.success_target": 0.9, "evaluation.claim_target": target})
        by_task = {c.claim.split(" solved")[0]: c.passed for c in transfer_claims(cfg, section) if " solved" in c.claim}
        assert by_task == {"task 0": True, "task 1": zero_shot_passes}
        assert [c.passed for c in identification_claims(cfg, [ident], None)] == [True, zero_shot_passes]
        cells = CellMatrix([[0.93]], [[0.9]], [[0.95]])
        assert pretrain_claim(cells, ["t"], ["h"], cfg.claim_target).passed is zero_shot_passes


def test_a_figure_is_intact_only_whole_and_unaltered(tmp_path):
    """What the report checks before it keeps a figure: a PNG cut anywhere (its end chunk too), a
    flipped bit or another file fails; a whole one and a whole GIF pass."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from PIL import Image

    from bullet_transfer.pipeline.validate import image_intact

    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1], [1, 0])
    good = tmp_path / "good.png"
    fig.savefig(good)
    data = good.read_bytes()
    mid = len(data) // 2
    cases = {"half": data[:mid], "no-end": data[:-12], "flipped": data[:mid] + bytes([data[mid] ^ 1]) + data[mid + 1:],
             "text": b"not an image"}
    assert image_intact(good)
    for name, damaged in cases.items():
        (tmp_path / f"{name}.png").write_bytes(damaged)
        assert not image_intact(tmp_path / f"{name}.png"), name
    gif = tmp_path / "anim.gif"
    frames = [Image.new("P", (8, 8), c) for c in (0, 1)]
    frames[0].save(gif, save_all=True, append_images=frames[1:])
    assert image_intact(gif)
    gif.write_bytes(gif.read_bytes()[: len(gif.read_bytes()) // 2])
    assert not image_intact(gif)
