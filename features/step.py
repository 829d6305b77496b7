"""STEP files with one named, coloured face per region (XCAF), and reading them back.

All OpenCASCADE code of the STEP export lives here; ``hetcad/io/step.py`` (atomic write, sidecar, hash)
and ``hetcad/loading.py`` (rebuilding a model) call these functions.

Writing: the region faces go into ONE ``TopoDS_Shell`` built from the faces as they are (the faces of a
``HetObject`` already share their common edges, so the shell keeps each shared edge once and the STEP
file has one ``EDGE_CURVE`` per shared edge), added to an XCAF document; each face is a sub-shape label
with a name (``TDataStd_Name``) and a surface colour (``XCAFDoc_ColorTool``, ``Quantity_TOC_sRGB`` so the
file's ``COLOUR_RGB`` holds exactly the given values). The writer runs with name and colour modes, with
``write.stepcaf.subshapes.name`` on (face names go into ``ADVANCED_FACE('name', ...)``) and, on OCP 8, the
AP242 metadata mode (a few ``hetcad_*`` string properties on the part). The header's time stamp is fixed
(:data:`FIXED_TIMESTAMP` unless given) so the same faces give byte-identical files.

Reading: ``STEPCAFControl_Reader`` with names and colours (and ``read.stepcaf.subshapes.name``); returns
every face of the file with its name and colour.

OCCT prints transfer statistics on the default messenger; the printers are silenced during a transfer
and restored afterwards (the library never prints).
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from hetcad.errors import LoadError, ModelError

__all__ = [
    "FIXED_TIMESTAMP",
    "StepFace",
    "write_step_faces",
    "read_step_faces",
    "unique_edges",
    "face_containing",
    "edges_through",
    "is_step_file",
    "upward_face",
]

FIXED_TIMESTAMP = "2000-01-01T00:00:00"
"""The time stamp written in every STEP header (reproducible output)."""


@dataclass(frozen=True)
class StepFace:
    """One face read from a STEP file: the face, its name ('' if none) and colour (None if none)."""

    face: object  # TopoDS_Face
    name: str
    color: tuple[float, float, float] | None


def _cast_face(shape: object) -> object:
    from OCP.TopoDS import TopoDS

    cast = getattr(TopoDS, "Face_s", None) or TopoDS.Face  # OCP 7.9: Face_s, OCP 8: Face
    return cast(shape)


def _cast_edge(shape: object) -> object:
    from OCP.TopoDS import TopoDS

    cast = getattr(TopoDS, "Edge_s", None) or TopoDS.Edge
    return cast(shape)


@contextlib.contextmanager
def _quiet_occt() -> Iterator[None]:
    """Silence OCCT's default messenger printers (transfer statistics) for the duration."""
    from OCP.Message import Message, Message_Gravity

    printers = Message.DefaultMessenger_s().Printers()
    saved = []
    for i in range(1, printers.Length() + 1):
        p = printers.Value(i)
        saved.append((p, p.GetTraceLevel()))
        p.SetTraceLevel(Message_Gravity.Message_Fail)
    try:
        yield
    finally:
        for p, level in saved:
            p.SetTraceLevel(level)


@contextlib.contextmanager
def _static_values(values: dict[str, int | str]) -> Iterator[None]:
    """Set OCCT's global ``Interface_Static`` parameters for the duration, then restore them."""
    from OCP.Interface import Interface_Static

    saved: dict[str, int | str] = {}
    for key, value in values.items():
        if isinstance(value, int):
            saved[key] = Interface_Static.IVal_s(key)
            Interface_Static.SetIVal_s(key, value)
        else:
            saved[key] = Interface_Static.CVal_s(key)
            Interface_Static.SetCVal_s(key, value)
    try:
        yield
    finally:
        for key, value in saved.items():
            if isinstance(value, int):
                Interface_Static.SetIVal_s(key, value)
            else:
                Interface_Static.SetCVal_s(key, value)


def _faces_of(shape: object) -> list[object]:
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer

    out = []
    ex = TopExp_Explorer(shape, TopAbs_FACE)
    while ex.More():
        out.append(_cast_face(ex.Current()))
        ex.Next()
    return out


def _check_color(c: Sequence[float], where: str) -> tuple[float, float, float]:
    try:
        rgb = tuple(float(v) for v in c)
    except (TypeError, ValueError):
        raise ModelError(f"{where}: colour must be three numbers in [0, 1], got {c!r}") from None
    if len(rgb) != 3 or not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in rgb):
        raise ModelError(f"{where}: colour must be three numbers in [0, 1], got {c!r}")
    return rgb  # type: ignore[return-value]


def _ascii(text: str, where: str) -> str:
    # STEP strings are ISO 10303-21 ASCII; OCCT escapes, but keep names simple and predictable.
    if not text.isascii() or any(ch in text for ch in "'\\\n\r"):
        raise ModelError(f"{where}: {text!r} must be printable ASCII without quotes or backslashes")
    return text


def write_step_faces(
    path: str | os.PathLike[str],
    faces: Sequence[object],
    names: Sequence[str],
    colors: Sequence[Sequence[float]],
    *,
    part_name: str = "hetcad",
    metadata: dict[str, str] | None = None,
    timestamp: str = FIXED_TIMESTAMP,
) -> None:
    """Write ``faces`` (TopoDS_Face, sharing their common edges) as ONE shell to a STEP file at ``path``.

    ``names[i]`` and ``colors[i]`` (sRGB in [0, 1]) go to face ``i``. ``metadata`` (string key ->
    string value) is written as AP242 user-defined properties of the part where the OCP version supports
    it (OCP 8: ``STEPCAFControl_Writer.SetMetadataMode``); ignored otherwise. Writes ``path`` directly:
    callers wanting an atomic write pass a temporary path and rename it.
    Raises ModelError on bad input and OSError (with the path) if OCCT cannot write the file.
    """
    from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
    from OCP.BRep import BRep_Builder
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Quantity import Quantity_Color, Quantity_TOC_sRGB
    from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_AsIs
    from OCP.TCollection import TCollection_ExtendedString, TCollection_HAsciiString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.TopoDS import TopoDS_Face, TopoDS_Shell
    from OCP.XCAFApp import XCAFApp_Application
    from OCP.XCAFDoc import XCAFDoc_ColorSurf, XCAFDoc_DocumentTool

    if not (len(faces) == len(names) == len(colors)) or not faces:
        raise ModelError(
            f"STEP export: need one name and one colour per face and at least one face, got "
            f"{len(faces)} faces, {len(names)} names, {len(colors)} colours"
        )
    for i, f in enumerate(faces):
        if not isinstance(f, TopoDS_Face) or f.IsNull():
            raise ModelError(f"STEP export: region {i} ({names[i]!r}) is not a TopoDS_Face")
    names = [_ascii(str(n), f"STEP export: region {i} name") for i, n in enumerate(names)]
    rgbs = [_check_color(c, f"STEP export: region {i} ({names[i]!r})") for i, c in enumerate(colors)]
    _ascii(part_name, "STEP export: part name")

    STEPCAFControl_Controller.Init_s()
    ap242 = hasattr(STEPCAFControl_Writer, "SetMetadataMode")  # OCP 8 (OCCT 8): AP242 user properties
    statics: dict[str, int | str] = {
        "write.stepcaf.subshapes.name": 1,
        "write.step.unit": "MM",
        "write.step.schema": "AP242DIS" if ap242 else "AP214IS",
    }

    shell = TopoDS_Shell()
    builder = BRep_Builder()
    builder.MakeShell(shell)
    for f in faces:
        builder.Add(shell, f)

    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    shape_tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    color_tool = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())
    label = shape_tool.AddShape(shell, False)
    TDataStd_Name.Set_s(label, TCollection_ExtendedString(part_name))
    for i, (f, name, rgb) in enumerate(zip(faces, names, rgbs)):
        sub = shape_tool.AddSubShape(label, f)
        if sub.IsNull():
            raise ModelError(f"STEP export: region {i} ({name!r}) could not be added to the shell")
        TDataStd_Name.Set_s(sub, TCollection_ExtendedString(name))
        color_tool.SetColor(sub, Quantity_Color(rgb[0], rgb[1], rgb[2], Quantity_TOC_sRGB), XCAFDoc_ColorSurf)

    with _quiet_occt(), _static_values(statics):  # the writer reads the schema when it is created
        writer = STEPCAFControl_Writer()
        writer.SetNameMode(True)
        writer.SetColorMode(True)
        writer.SetLayerMode(False)
        if metadata and ap242:
            from OCP.TDataStd import TDataStd_NamedData

            named = TDataStd_NamedData.Set_s(label)
            for key in sorted(metadata):
                named.SetString(TCollection_ExtendedString(_ascii(key, "STEP metadata key")),
                                TCollection_ExtendedString(_ascii(metadata[key], "STEP metadata value")))
            writer.SetMetadataMode(True)
        if not writer.Transfer(doc, STEPControl_AsIs):
            raise ModelError("STEP export: OCCT could not transfer the region shell")
        model = writer.ChangeWriter().Model()
        header = APIHeaderSection_MakeHeader(model)
        header.SetName(TCollection_HAsciiString(part_name))
        header.SetTimeStamp(TCollection_HAsciiString(timestamp))
        header.SetAuthorValue(1, TCollection_HAsciiString("hetcad"))
        header.SetOrganizationValue(1, TCollection_HAsciiString("hetcad"))
        header.Apply(model)
        status = writer.Write(os.fspath(path))
    if status != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise OSError(f"OCCT could not write the STEP file {os.fspath(path)!r} ({status.name})")


def is_step_file(path: str | os.PathLike[str]) -> bool:
    """True if the file starts like an ISO 10303-21 (STEP part 21) file."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError:
        return False
    return head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"ISO-10303-21;")


def read_step_faces(path: str | os.PathLike[str]) -> list[StepFace]:
    """Every face of the STEP file at ``path`` with its name and surface colour, in file order.

    Raises LoadError naming the file if it is not a STEP file, cannot be read or holds no face.
    """
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Quantity import Quantity_Color
    from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Reader
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDF import TDF_Label

    try:  # OCP 7.9
        from OCP.TDF import TDF_LabelSequence
    except ImportError:  # OCP 8: collections moved
        from OCP.collections import Sequence_TDF_Label as TDF_LabelSequence
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFApp import XCAFApp_Application
    from OCP.XCAFDoc import XCAFDoc_ColorGen, XCAFDoc_ColorSurf, XCAFDoc_DocumentTool

    spath = os.fspath(path)
    if not is_step_file(spath):
        raise LoadError(f"{spath}: not a STEP file (it does not start with 'ISO-10303-21;')")
    STEPCAFControl_Controller.Init_s()
    reader = STEPCAFControl_Reader()
    reader.SetNameMode(True)
    reader.SetColorMode(True)
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    with _quiet_occt(), _static_values({"read.stepcaf.subshapes.name": 1}):
        status = reader.ReadFile(spath)
        if status != IFSelect_ReturnStatus.IFSelect_RetDone:
            raise LoadError(f"{spath}: OCCT could not read the STEP file ({status.name})")
        if not reader.Transfer(doc):
            raise LoadError(f"{spath}: OCCT could not transfer the STEP file's shapes")
    shape_tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    color_tool = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())
    labels = TDF_LabelSequence()
    shape_tool.GetFreeShapes(labels)
    out: list[StepFace] = []
    for i in range(1, labels.Length() + 1):
        top = labels.Value(i)
        shape = shape_tool.GetShape_s(top)
        for face in _faces_of(shape):
            name = ""
            sub = TDF_Label()
            if shape_tool.FindSubShape(top, face, sub):
                attr = TDataStd_Name()
                if sub.FindAttribute(TDataStd_Name.GetID_s(), attr):
                    name = attr.Get().ToExtString()
            color = None
            q = Quantity_Color()
            if color_tool.GetColor(face, XCAFDoc_ColorSurf, q) or color_tool.GetColor(face, XCAFDoc_ColorGen, q):
                r, g, b = q.Values(_srgb())
                color = (float(r), float(g), float(b))
            out.append(StepFace(face=face, name=name, color=color))
    if not out:
        raise LoadError(f"{spath}: the STEP file holds no face")
    return out


def _srgb() -> object:
    from OCP.Quantity import Quantity_TOC_sRGB

    return Quantity_TOC_sRGB


def unique_edges(faces: Sequence[object]) -> list[object]:
    """The distinct edges (``TopoDS_Edge``, by identity, orientation ignored) of ``faces``, in order."""
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    from features.occ import IndexedMapOfShape

    comp = TopoDS_Compound()
    b = BRep_Builder()
    b.MakeCompound(comp)
    for f in faces:
        b.Add(comp, f)
    emap = IndexedMapOfShape()
    TopExp.MapShapes_s(comp, TopAbs_EDGE, emap)
    return [_cast_edge(emap.FindKey(i)) for i in range(1, emap.Extent() + 1)]


def face_containing(faces: Sequence[object], point: Sequence[float], tolerance: float) -> int:
    """Index of the first face whose interior contains ``point`` (x, y), or -1."""
    from OCP.BRepClass import BRepClass_FaceClassifier
    from OCP.gp import gp_Pnt
    from OCP.TopAbs import TopAbs_IN

    p = gp_Pnt(float(point[0]), float(point[1]), 0.0)
    for i, f in enumerate(faces):
        if BRepClass_FaceClassifier(f, p, tolerance).State() == TopAbs_IN:
            return i
    return -1


def edges_through(
    edges: Sequence[object], points: NDArray[np.float64], tolerance: float
) -> list[int]:
    """Indices of the edges that pass within ``tolerance`` of EVERY point of ``points`` ``(s, 2)``."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape
    from OCP.gp import gp_Pnt

    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    vertices = [BRepBuilderAPI_MakeVertex(gp_Pnt(float(x), float(y), 0.0)).Vertex() for x, y in pts]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    hits = []
    for i, e in enumerate(edges):
        box = Bnd_Box()
        BRepBndLib.Add_s(e, box)  # cheap, enlarged by the edge tolerance: a prefilter only
        pmin, pmax = box.CornerMin(), box.CornerMax()  # (Bnd_Box.Get() is not wrapped on OCP 8)
        x0, y0, x1, y1 = pmin.X(), pmin.Y(), pmax.X(), pmax.Y()
        if lo[0] > x1 + tolerance or lo[1] > y1 + tolerance or hi[0] < x0 - tolerance or hi[1] < y0 - tolerance:
            continue
        ok = True
        for v in vertices:
            d = BRepExtrema_DistShapeShape(v, e)
            if not d.IsDone() or d.Value() > tolerance:
                ok = False
                break
        if ok:
            hits.append(i)
    return hits


def upward_face(face: object) -> object:
    """The face with its normal along +Z (STEP faces keep their orientation; be safe)."""
    from OCP.BRepGProp import BRepGProp_Face
    from OCP.gp import gp_Pnt, gp_Vec
    from OCP.TopoDS import TopoDS

    prop = BRepGProp_Face(face)
    u0, u1, v0, v1 = prop.Bounds()
    p, n = gp_Pnt(), gp_Vec()
    prop.Normal(0.5 * (u0 + u1), 0.5 * (v0 + v1), p, n)
    if n.Z() >= 0.0:
        return face
    cast = getattr(TopoDS, "Face_s", None) or TopoDS.Face
    return cast(face.Reversed())
