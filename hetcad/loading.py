"""``hetcad.load(path)``: rebuild a heterogeneous object from ``PART.step`` + ``PART.step.json``.

No code of any kind is executed: the sidecar is parsed with :mod:`json` and validated against a fixed
schema (:mod:`features.sidecar`); the STEP file is read by OCCT's STEP reader (:mod:`features.step`).

Steps: find the pair (``path`` may name either file; the sidecar names its STEP file, which must be a plain
file name in the same directory); check the STEP file's SHA-256 against the sidecar; read the faces; match
each region of the sidecar to the face that contains its sample point (one face per region, and the
face's STEP name must be the region's name); find each named curve as the one edge of the faces passing
through its sample points; build a :class:`features.model.HetObject`.

Compositions: STEP stores coordinates with about 12 significant digits, so the reloaded faces (and the
bounding square computed from them) may differ from the original ones by ~1e-12 of the model size. The
material functions are evaluated with the length scale stored in the sidecar (the original model's size),
not the reloaded one, so compositions at a point are those of the original model, bit for bit.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hetcad.errors import LoadError, ModelError

__all__ = ["load", "StoredScale"]


class StoredScale:
    """A material function evaluated with a fixed length scale (the one stored in the sidecar).

    Wraps a :class:`features.functions.MaterialFunction`; ``compositions`` and ``lipschitz`` ignore the
    ``scale`` they are given and use :attr:`scale`; everything else is the wrapped function's.
    """

    def __init__(self, function: Any, scale: float) -> None:
        self.function = function
        self.scale = float(scale)
        self.n_materials = function.n_materials

    def compositions(self, points: ArrayLike, scale: float) -> NDArray[np.float64]:
        return self.function.compositions(points, self.scale)

    def lipschitz(self, scale: float, bounds: tuple[float, float, float, float]) -> float | None:
        return self.function.lipschitz(self.scale, bounds)

    def to_dict(self) -> dict[str, Any]:
        return self.function.to_dict()

    def describe(self) -> str:
        return self.function.describe()

    def __repr__(self) -> str:
        return self.function.describe()


def _pair(path: Path) -> tuple[Path, Path, Any]:
    from features.sidecar import SIDECAR_SUFFIX, parse_sidecar

    if path.name.lower().endswith(".json"):
        json_path = path
        step_path = None
    else:
        json_path = Path(str(path) + SIDECAR_SUFFIX)
        step_path = path
        if not path.is_file():
            raise LoadError(f"{path}: no such STEP file")
        if not json_path.is_file():
            raise LoadError(
                f"{path}: no sidecar {json_path.name!r} beside it (a hetcad STEP file needs its JSON sidecar "
                "for the materials)"
            )
    if not json_path.is_file():
        raise LoadError(f"{json_path}: no such sidecar file")
    from features.sidecar import MAX_BYTES

    size = json_path.stat().st_size
    if size > MAX_BYTES:
        raise LoadError(f"{json_path}: file of {size} bytes is larger than {MAX_BYTES}")
    try:
        data = json_path.read_bytes()
    except OSError as exc:
        raise LoadError(f"{json_path}: cannot read: {exc.strerror or exc}") from exc
    side = parse_sidecar(data, str(json_path))
    if step_path is None:
        step_path = json_path.parent / side.step_file
        if not step_path.is_file():
            raise LoadError(f"{json_path}: step_file: {side.step_file!r} does not exist beside the sidecar")
    elif side.step_file != step_path.name:
        raise LoadError(
            f"{json_path}: step_file: the sidecar belongs to {side.step_file!r}, not to {step_path.name!r}"
        )
    return step_path, json_path, side


def load(path: str | os.PathLike[str]) -> Any:
    """The heterogeneous object stored in ``PART.step`` + ``PART.step.json``.

    ``path`` names the STEP file or its sidecar. Returns a :class:`features.model.HetObject`.
    Raises LoadError naming the file (and, for the sidecar, the JSON path) of the first problem.
    """
    from features.model import HetObject
    from features.step import (
        edges_through,
        face_containing,
        is_step_file,
        read_step_faces,
        unique_edges,
        upward_face,
    )

    step_path, json_path, side = _pair(Path(path))
    if not is_step_file(step_path):
        raise LoadError(f"{step_path}: not a STEP file (it does not start with 'ISO-10303-21;')")
    try:
        sha = hashlib.sha256(step_path.read_bytes()).hexdigest()
    except OSError as exc:
        raise LoadError(f"{step_path}: cannot read: {exc.strerror or exc}") from exc
    if sha != side.step_sha256:
        raise LoadError(
            f"{json_path}: step_sha256: {step_path.name!r} has SHA-256 {sha}, the sidecar expects "
            f"{side.step_sha256} (the STEP file was changed or does not belong to this sidecar)"
        )

    faces = read_step_faces(step_path)
    if len(faces) != len(side.regions):
        raise LoadError(
            f"{step_path}: holds {len(faces)} faces but the sidecar {json_path.name!r} lists "
            f"{len(side.regions)} regions"
        )
    tol = side.tolerances
    shapes = [f.face for f in faces]
    order: list[int] = []
    for r in side.regions:
        k = face_containing(shapes, r.sample_point, tol.geometry)
        if k < 0:
            raise LoadError(
                f"{json_path}: regions[{r.index}].sample_point: {list(r.sample_point)} lies in no face of "
                f"{step_path.name!r}"
            )
        if k in order:
            raise LoadError(
                f"{json_path}: regions[{r.index}].sample_point: lies in the face of region "
                f"{side.regions[order.index(k)].name!r} too"
            )
        if faces[k].name and faces[k].name != r.name:
            raise LoadError(
                f"{json_path}: regions[{r.index}].name: {r.name!r}, but the STEP face there is named "
                f"{faces[k].name!r}"
            )
        order.append(k)

    edges = unique_edges([shapes[k] for k in order])
    named: dict[str, list[Any]] = {}
    match_tol = 10.0 * tol.geometry
    for i, e in enumerate(side.named_edges):
        found = []
        for j, pts in enumerate(e.curves):
            hits = edges_through(edges, pts, match_tol)
            if len(hits) != 1:
                what = "no edge" if not hits else f"{len(hits)} edges"
                raise LoadError(
                    f"{json_path}: named_edges[{i}].curves[{j}]: {what} of {step_path.name!r} pass through "
                    f"the sample points of edge {e.name!r}"
                )
            found.append(edges[hits[0]])
        named[e.name] = found

    functions = [StoredScale(r.function, tol.size) for r in side.regions]
    try:
        obj = HetObject(
            regions=[upward_face(shapes[k]) for k in order],
            functions=functions,
            region_names=[r.name for r in side.regions],
            materials=list(side.materials),
            named_source_edges=named,
            name=side.name,
            description=f"loaded from {step_path.name}",
        )
    except ModelError as exc:
        raise LoadError(f"{step_path}: the stored model is not valid: {exc}") from exc
    lost = sorted(n for n, ids in obj.named_edges.items() if not ids)
    if lost:
        raise LoadError(f"{json_path}: named_edges: {lost} not found on the reloaded faces")
    return obj
