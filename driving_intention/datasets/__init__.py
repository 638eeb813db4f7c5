"""Dataset folders -> scenes. The format is recognised from the folder's content.

* a folder of CommonRoad XML scenes (2018b / 2020a)       -> datasets/commonroad.py
* a folder of NGSIM per-vehicle CSV files                 -> datasets/ngsim_csv.py
* a SUMO simulation folder written by `simulate`          -> datasets/sumo.py
* a rosbag2 folder (metadata.yaml; mcap or sqlite3)         -> datasets/rosbag.py

`load_folder` reads every file of the recognised kind. A file that cannot be read is reported
(logged, and listed in `LoadResult.errors`, naming the file and the place) and skipped, unless
``strict=True``, which raises. The same holds for the scenes of a bag (datasets/rosbag.py): a scene
that cannot be rebuilt is reported and skipped; a bag that cannot be opened at all is an error.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from ..tracks import Scene

log = logging.getLogger(__name__)


class DatasetError(ValueError):
    """A dataset folder that is missing, empty, of no known format, or (strict) has a bad file."""


@dataclass
class LoadResult:
    kind: str
    scenes: list[Scene]
    errors: list[str] = field(default_factory=list)


CORPUS_FILE = "corpus.json"      # a folder of SUMO runs over several roads (corpus.py)


def detect(folder: str | Path) -> str:
    """'commonroad', 'ngsim_csv', 'sumo', 'sumo_corpus' or 'rosbag' for a dataset folder, else DatasetError."""
    from .commonroad import is_commonroad_file
    from .ngsim_csv import is_ngsim_csv
    from .rosbag import is_rosbag_folder
    from .sumo import is_sumo_folder

    folder = Path(folder)
    if not folder.exists():
        raise DatasetError(f"dataset folder not found: {folder}")
    if not folder.is_dir():
        raise DatasetError(f"not a folder: {folder} (give the folder that holds the dataset files)")
    if is_rosbag_folder(folder):
        return "rosbag"
    if is_sumo_folder(folder):
        return "sumo"
    if (folder / CORPUS_FILE).is_file():
        return "sumo_corpus"
    xml = sorted(folder.glob("*.xml"))
    if xml and any(is_commonroad_file(p) for p in xml[:5]):
        return "commonroad"
    csvs = sorted(folder.glob("*.csv"))
    if csvs and any(is_ngsim_csv(p) for p in csvs[:5]):
        return "ngsim_csv"
    names = ", ".join(p.name for p in sorted(folder.iterdir())[:5]) or "nothing"
    raise DatasetError(
        f"{folder}: no known dataset format (expected CommonRoad *.xml scenes, NGSIM per-vehicle *.csv "
        f"files with columns Vehicle_ID, Global_Time, local_x(m), local_y(m), v_Vel(m), or a SUMO folder "
        f"from `driving-intention simulate`); found: {names}")


def load_folder(folder: str | Path, strict: bool = False, limit: int | None = None,
                progress: bool = False) -> LoadResult:
    from . import commonroad, ngsim_csv, sumo

    folder = Path(folder)
    kind = detect(folder)
    if kind == "sumo":
        return LoadResult(kind, [sumo.read_folder(folder)])
    if kind == "sumo_corpus":              # `driving-intention corpus`: one SUMO folder per road
        import json
        try:
            roads = json.loads((folder / CORPUS_FILE).read_text())["roads"]
            subs = [folder / r["folder"] for r in roads]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DatasetError(f"{folder / CORPUS_FILE}: not a corpus manifest ({exc})") from None
        subs = subs if limit is None else subs[:limit]
        return LoadResult(kind, [sumo.read_folder(p) for p in subs])
    if kind == "rosbag":
        from . import rosbag
        contents = rosbag.read_bag(folder, progress=progress, strict=strict)
        scenes = contents.scenes
        return LoadResult(kind, scenes if limit is None else scenes[:limit], list(contents.errors))
    if kind == "commonroad":
        files = [p for p in sorted(folder.glob("*.xml")) if commonroad.is_commonroad_file(p)]
        reader = commonroad.read_scene
    else:
        files = [p for p in sorted(folder.glob("*.csv"), key=_natural) if ngsim_csv.is_ngsim_csv(p)]
        reader = ngsim_csv.read_vehicle
    if limit is not None:
        files = files[:limit]
    result = LoadResult(kind, [])
    it = files
    if progress:
        from ..progress import bar as tqdm
        it = tqdm(files, desc=f"reading {folder.name}", unit="file", leave=False)
    for path in it:
        try:
            result.scenes.append(reader(path))
        except Exception as exc:  # noqa: BLE001 - one bad file must not end the whole folder
            text = str(exc) if isinstance(exc, ValueError) else f"{path}: {type(exc).__name__}: {exc}"
            if strict:
                raise DatasetError(text) from None
            log.warning("skipped %s", text)
            result.errors.append(text)
    if not result.scenes:
        raise DatasetError(f"{folder}: no readable {kind} files" + (f" ({len(result.errors)} failed)" if result.errors else ""))
    return result


def _natural(p: Path):
    return (0, int(p.stem)) if p.stem.isdigit() else (1, p.stem)
