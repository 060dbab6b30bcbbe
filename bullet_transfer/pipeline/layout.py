"""The run folder: every path, file name and artifact key, in one place.

A run folder (``bullet-transfer run --out DIR``)::

    DIR/run.json, config.yaml, .lock       the run record, its config, the lock (run/)
    DIR/seed_<s>/                          one SeedFolder per seed (below)
    DIR/baselines/summary.json             --baselines; variants pretrain under baselines/<variant>/seed_<s>/
    DIR/transfer_map/summary.json          --transfer-map (paper.json: the paper mode's, beside an adapter's)
    DIR/index.html, summary.json, summary.csv, figures/*.png, *.gif, figures/.hashes.json   the report

A seed folder (also what ``bullet-transfer pretrain --out`` makes)::

    checkpoint.pt, metrics.csv                        pretraining
    estimator.pt                                      online identification's estimator
    transfer/<hardware>/embedding.pt, history.csv, result.json
    evaluation/cells.npz, summary.json                final evaluation
    identification/<hardware>.json

A sweep folder holds ``sweep.json``, ``config.yaml``, ``runs/seed_<s>/`` (a run folder per seed)
and ``seed_<s>`` links to ``runs/seed_<s>/seed_<s>``, so it reads as a run folder too.

Adding an artifact: declare it here (and in :meth:`RunFolder.expected_files`), write it in its
stage, give it a schema in ``pipeline/validate.py`` and read it only through that.
``tests/test_pipeline.py`` checks a finished run folder against this module.

What produced an artifact is recorded in the artifact itself, as its ``provenance`` (config
name and hash, seed, ``stage``, ``layout_version`` = LAYOUT_VERSION, package versions, git
commit, CPU): a key of the payload in checkpoint.pt, estimator.pt and embedding.pt, a key of the
object in result.json, evaluation/summary.json and identification/<hw>.json, and in cells.npz
the 0-d string array PROVENANCE_KEY holding its CELLS_PROVENANCE keys as JSON. The two csv files cannot hold it
without breaking csv readers; they belong to their stage's record: metrics.csv to checkpoint.pt
(its row count and last env steps must match the finished checkpoint's iteration and env
steps), history.csv to result.json (one row per transfer iteration). run.json holds the config
hash every artifact of a run folder must carry; config.yaml repeats it in its first line.
Every reader checks all of this in ``pipeline/validate.py``; a damaged or foreign artifact is
an ``ArtifactError`` naming the file (exit 2), and ``run`` moves it aside
(``<name>.corrupt-<time>``) and rebuilds its stage and the stages after it. NaN or inf weights
in a torch file stay exit 3 in every command, ``run`` included (a diverged training is not
rebuilt).
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

# Version of this layout and of the artifacts in it, recorded in run.json. A folder written
# by another version is refused with a message naming both (see pipeline/artifacts.py).
LAYOUT_VERSION = 2
# The cells.npz key of its provenance (a 0-d unicode array: JSON of these provenance keys only,
# so that the file is a function of config and seed; the rest is in evaluation/summary.json).
PROVENANCE_KEY = "provenance"
CELLS_PROVENANCE = ("config_name", "config_hash", "seed", "stage", "layout_version")

# ----------------------------------------------------------------------------- cells.npz keys
PRETRAIN_PREFIX = "pretrain"
CELL_FIELDS = ("success", "distance", "true_paths", "observed_paths", "tasks", "hardware")


def transfer_prefix(hardware: str) -> str:
    """The cells.npz / evaluation summary prefix of a new profile."""
    return f"transfer_{hardware}"


def cells_key(prefix: str, what: str) -> str:
    """cells.npz key: ``cells_key("pretrain", "success")`` -> ``pretrain_success``."""
    if what not in CELL_FIELDS:
        raise KeyError(f"unknown cells field {what!r}; one of {CELL_FIELDS}")
    return f"{prefix}_{what}"


def success_key(prefix: str) -> str:
    """evaluation/summary.json key of the success matrix of ``prefix``."""
    return f"{prefix}_success"


def move_aside(path: Path, tag: str = "corrupt") -> Path | None:
    """Rename ``path`` to ``<name>.<tag>-<time>`` beside it (never over another file); None when
    there is nothing to move."""
    if not path.exists() and not path.is_symlink():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%S")
    target, k = path.with_name(f"{path.name}.{tag}-{stamp}"), 1
    while target.exists():
        target, k = path.with_name(f"{path.name}.{tag}-{stamp}.{k}"), k + 1
    path.rename(target)
    return target


# ----------------------------------------------------------------------------- seed folder
class SeedFolder:
    """The artifacts of one seed: pretraining, transfers, evaluation, identification."""

    CHECKPOINT = "checkpoint.pt"
    METRICS = "metrics.csv"
    ESTIMATOR = "estimator.pt"
    TENSORBOARD = "tensorboard"

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def of(cls, folder: "SeedFolder | str | Path") -> "SeedFolder":
        return folder if isinstance(folder, SeedFolder) else cls(folder)

    def __repr__(self) -> str:
        return f"SeedFolder({str(self.path)!r})"

    def __str__(self) -> str:
        return str(self.path)

    def __fspath__(self) -> str:
        return str(self.path)

    @property
    def checkpoint(self) -> Path:
        return self.path / self.CHECKPOINT

    @property
    def metrics(self) -> Path:
        return self.path / self.METRICS

    @property
    def tensorboard(self) -> Path:
        """TensorBoard event files of pretraining, only with ``--tensorboard`` (their names carry
        a time and host, so they are not among :meth:`expected_files`)."""
        return self.path / self.TENSORBOARD

    @property
    def estimator(self) -> Path:
        """The online-identification estimator, trained after pretraining."""
        return self.path / self.ESTIMATOR

    # transfer/<hardware>/
    def transfer_dir(self, hardware: str) -> Path:
        return self.path / "transfer" / hardware

    def transfer_embedding(self, hardware: str) -> Path:
        return self.transfer_dir(hardware) / "embedding.pt"

    def transfer_history(self, hardware: str) -> Path:
        return self.transfer_dir(hardware) / "history.csv"

    def transfer_result(self, hardware: str) -> Path:
        return self.transfer_dir(hardware) / "result.json"

    def transferred(self, names: Iterable[str]) -> list[str]:
        """Those of ``names`` (in order) whose transfer finished here. Only names the config
        defines are looked up, so a stray folder under transfer/ is never read."""
        return [h for h in names if self.transfer_embedding(h).is_file()]

    # evaluation/
    @property
    def evaluation_dir(self) -> Path:
        return self.path / "evaluation"

    @property
    def cells(self) -> Path:
        return self.evaluation_dir / "cells.npz"

    @property
    def evaluation_summary(self) -> Path:
        return self.evaluation_dir / "summary.json"

    def evaluation_for(self, episodes: int | None, run_episodes: int) -> tuple[Path, Path]:
        """(cells.npz, summary.json) of an evaluation with ``episodes`` per cell: the run's own
        when that is the run's number (``run_episodes``) or None, else beside it in
        ``evaluation/episodes_<n>/`` (``evaluate --episodes N`` never writes over the run's)."""
        if episodes is None or episodes == run_episodes:
            return self.cells, self.evaluation_summary
        other = self.evaluation_dir / f"episodes_{episodes}"
        return other / "cells.npz", other / "summary.json"

    # identification/
    def identification(self, hardware: str) -> Path:
        return self.path / "identification" / f"{hardware}.json"

    def expected_files(self, new_hardware: Sequence[str], identified: Sequence[str],
                       estimator: bool = False) -> set[str]:
        """Relative paths of every file a finished seed folder holds."""
        out = {self.CHECKPOINT, self.METRICS, "evaluation/cells.npz", "evaluation/summary.json"}
        if estimator:
            out.add(self.ESTIMATOR)
        for h in new_hardware:
            out |= {f"transfer/{h}/{f}" for f in ("embedding.pt", "history.csv", "result.json")}
        out |= {f"identification/{h}.json" for h in identified}
        return out


# ----------------------------------------------------------------------------- run folder
_SEED_DIR = re.compile(r"seed_(\d+)$")


class RunFolder:
    """A run folder (or a sweep folder, which reads as one through its seed links)."""

    RECORD = "run.json"
    LOCK = ".lock"
    CONFIG = "config.yaml"
    INDEX = "index.html"
    FIGURES = "figures"
    FIGURE_HASHES = ".hashes.json"
    SUMMARY_JSON = "summary.json"
    SUMMARY_CSV = "summary.csv"
    SWEEP_RECORD = "sweep.json"

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def of(cls, folder: "RunFolder | str | Path") -> "RunFolder":
        return folder if isinstance(folder, RunFolder) else cls(folder)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    def __str__(self) -> str:
        return str(self.path)

    def __fspath__(self) -> str:
        return str(self.path)

    def file(self, name: str) -> Path:
        return self.path / name

    @property
    def record(self) -> Path:
        return self.path / self.RECORD

    @property
    def lock(self) -> Path:
        return self.path / self.LOCK

    @property
    def config_file(self) -> Path:
        return self.path / self.CONFIG

    @property
    def index(self) -> Path:
        return self.path / self.INDEX

    @property
    def figures_dir(self) -> Path:
        return self.path / self.FIGURES

    @property
    def figure_hashes(self) -> Path:
        return self.figures_dir / self.FIGURE_HASHES

    @property
    def summary_json(self) -> Path:
        return self.path / self.SUMMARY_JSON

    @property
    def summary_csv(self) -> Path:
        return self.path / self.SUMMARY_CSV

    def stale_temporaries(self) -> list[Path]:
        """``.*.tmp`` files under the folder (core.io.atomic_write's, left by a kill mid-write);
        sweep links are not followed."""
        out, todo = [], [self.path]
        while todo:
            d = todo.pop()
            for p in d.iterdir() if d.is_dir() else ():
                if p.is_dir() and not p.is_symlink():
                    todo.append(p)
                elif p.name.startswith(".") and p.name.endswith(".tmp") and p.is_file() and not p.is_symlink():
                    out.append(p)
        return sorted(out)

    # seeds
    def seed(self, seed: int) -> SeedFolder:
        return SeedFolder(self.path / f"seed_{seed}")

    def seed_folders(self) -> list[SeedFolder]:
        """The pretraining folders here, by seed: the folder itself when it is a seed folder
        (``pretrain --out``), else its ``seed_<s>`` folders that hold a checkpoint."""
        if (self.path / SeedFolder.CHECKPOINT).is_file():
            return [SeedFolder(self.path)]
        found = [(int(m.group(1)), p) for p in self.path.glob("seed_*")
                 if (m := _SEED_DIR.match(p.name)) and (p / SeedFolder.CHECKPOINT).is_file()]
        return [SeedFolder(p) for _, p in sorted(found)]

    # optional stages
    @property
    def baselines_dir(self) -> Path:
        return self.path / "baselines"

    @property
    def baselines_summary(self) -> Path:
        return self.baselines_dir / "summary.json"

    def baseline_seed(self, variant: str, seed: int) -> SeedFolder:
        return SeedFolder(self.baselines_dir / variant / f"seed_{seed}")

    @property
    def transfer_map_dir(self) -> Path:
        return self.path / "transfer_map"

    @property
    def transfer_map_summary(self) -> Path:
        return self.transfer_map_dir / "summary.json"

    @property
    def transfer_map_paper(self) -> Path:
        """The paper mode's map beside another adapter's (transfer_map.compare_paper_mode)."""
        return self.transfer_map_dir / "paper.json"

    @property
    def transfer_map_finetune(self) -> Path:
        """The fine-tune-everything baseline's map (transfer_map.compare_finetune)."""
        return self.transfer_map_dir / "finetune.json"

    # sweeps
    @property
    def sweep_record(self) -> Path:
        return self.path / self.SWEEP_RECORD

    def sweep_run(self, seed: int) -> "RunFolder":
        """The complete run folder of one seed of a sweep."""
        return RunFolder(self.path / "runs" / f"seed_{seed}")

    def sweep_link(self, seed: int) -> Path:
        """``seed_<s>`` -> ``runs/seed_<s>/seed_<s>``: the sweep folder then reads as a run folder."""
        return self.path / f"seed_{seed}"

    @staticmethod
    def sweep_link_target(seed: int) -> Path:
        return Path("runs") / f"seed_{seed}" / f"seed_{seed}"

    def report_files(self, figures: Iterable[str]) -> set[str]:
        """Relative paths of the report's files, given the figure names it drew."""
        out = {self.INDEX, self.SUMMARY_JSON, self.SUMMARY_CSV}
        figures = list(figures)
        if figures:
            out |= {f"{self.FIGURES}/{n}" for n in figures} | {f"{self.FIGURES}/{self.FIGURE_HASHES}"}
        return out

    def expected_files(self, seeds: Sequence[int], new_hardware: Sequence[str], identified: Sequence[str],
                       figures: Iterable[str], baselines: Sequence[str] = (), transfer_map: bool = False,
                       estimator: bool = False) -> set[str]:
        """Relative paths of every file a finished ``run`` leaves here (the lock included).
        ``baselines``: the variants pretrained under baselines/ (empty: not run)."""
        out = {self.RECORD, self.LOCK, self.CONFIG} | self.report_files(figures)
        for s in seeds:
            out |= {f"seed_{s}/{f}" for f in self.seed(s).expected_files(new_hardware, identified, estimator)}
        if baselines:
            out.add("baselines/summary.json")
            for v in baselines:
                for f in self.baseline_seed(v, seeds[0]).expected_files(new_hardware[:1], ()):
                    out.add(f"baselines/{v}/seed_{seeds[0]}/{f}")
        if transfer_map:
            out.add("transfer_map/summary.json")
        return out
