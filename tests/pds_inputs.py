"""The committed Mars 2020 test products (tests/data/m20_stereo_pds_sol709_711) and other
layouts of the same pixels made from them in a few milliseconds: a detached PDS3 label, a PDS4
label, a bare VICAR file, a crop, and broken copies (truncated, pointer past the end, no camera
model). Used by tests/test_products.py, tests/test_session_toml.py and the robustness corpus."""

from __future__ import annotations

import importlib.util
import re
import shutil
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
M20 = REPO / "tests" / "data" / "m20_stereo_pds_sol709_711"
ZL = M20 / "ZL0_0711_0730060145_020RAD_N0332864ZCAM03552_0630LMA01.IMG"  # Mastcam-Z 63 mm
ZR = M20 / "ZR0_0711_0730060314_988RAD_N0332864ZCAM03552_0630LMA01.IMG"
NL = M20 / "NLMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG"  # Navcam
NR = M20 / "NRMV0709_0729882743_168RAD_N0332841TRAV00262_0A02LLJ01.IMG"

#: the crops' origins in the full frames (tests/data/m20_stereo_pds_sol709_711/README.md)
ZCAM_CROP = (312, 344)
NAVCAM_CROP = (128, 240)


def _make_copies():
    spec = importlib.util.spec_from_file_location("m20_make_copies", M20 / "make_copies.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def odl_label(product: Path) -> tuple[str, int, int]:
    """(attached ODL label text, RECORD_BYTES, LABEL_RECORDS) of a PDS3 product."""
    head = product.read_bytes()[:65536].decode("latin-1")
    rb = int(re.search(r"^RECORD_BYTES\s*=\s*(\d+)", head, re.M).group(1))
    n = int(re.search(r"^LABEL_RECORDS\s*=\s*(\d+)", head, re.M).group(1))
    return head[: rb * n].rstrip("\0 "), rb, n


def record(label: str, key: str) -> int:
    return int(re.search(rf"^{re.escape(key)}\s*=\s*(\d+)", label, re.M).group(1))


def detached(product: Path, dst: Path) -> Path:
    """``dst``/NAME.IMG (a copy of the product) and NAME.LBL, a detached label whose
    ``^IMAGE = ("NAME.IMG", n)`` points into it; returns the .LBL."""
    dst.mkdir(parents=True, exist_ok=True)
    img = shutil.copy(product, dst / product.name)
    label, _, _ = odl_label(product)
    n = record(label, "^IMAGE")
    label = re.sub(r"^\^IMAGE\s*=\s*\d+", f'^IMAGE = ("{product.name}", {n})', label,
                   count=1, flags=re.M)
    label = re.sub(r"^\^IMAGE_HEADER\s*=\s*\d+\s*$", "", label, count=1, flags=re.M)
    lbl = Path(img).with_suffix(".LBL")
    lbl.write_text(label + "\r\nEND\r\n", encoding="latin-1")
    return lbl


def vicar_file(product: Path, dst: Path) -> Path:
    """The product's VICAR part (VICAR label + pixels, from ``^IMAGE_HEADER`` on) as a bare
    VICAR file ``dst``."""
    label, rb, _ = odl_label(product)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(product.read_bytes()[(record(label, "^IMAGE_HEADER") - 1) * rb:])
    return dst


def _vec_xml(tag: str, names, values) -> str:
    inner = "".join(f"<geom:{n}>{v!r}</geom:{n}>" for n, v in zip(names, values))
    return f"<geom:{tag}>{inner}</geom:{tag}>"


def pds4(product: Path, dst: Path, *, cfa_state: str = "Encoded",
         window: tuple[int, int, int, int] | None = None) -> Path:
    """``dst``/NAME.IMG (a copy) and NAME.xml, a PDS4 label for its pixels: Array_2D_Image at
    the PDS3 ``^IMAGE`` offset (SignedMSB2), the label's scaling, the camera model as
    ``geom:CAHVOR_Model``/``CAHVORE_Model`` and the CFA as ``img:Color_Filter_Array``.

    ``window`` (x0, y0, w, h; even x0, y0 keep the Bayer phase): instead of the copy, the
    window's pixels alone in NAME.dat, the model moved to it (H - x0 A, V - y0 A): a small
    product made in milliseconds."""
    import numpy as np

    from lunarviz.products import read_product

    p = read_product(product)
    lab = p.label
    offset = (int(lab["^IMAGE"]) - 1) * int(lab["RECORD_BYTES"])
    cm = dict(p.camera_model)
    data_name = product.name
    shape = p.dn.shape
    if window is not None:
        x0, y0, w, h = window
        a = np.asarray(cm["MODEL_COMPONENT_2"])
        cm["MODEL_COMPONENT_3"] = list(np.asarray(cm["MODEL_COMPONENT_3"]) - x0 * a)
        cm["MODEL_COMPONENT_4"] = list(np.asarray(cm["MODEL_COMPONENT_4"]) - y0 * a)
        cut = np.ascontiguousarray(p.dn[y0:y0 + h, x0:x0 + w]).astype(">i2")
        data_name, offset, shape = product.stem + ".dat", 0, cut.shape
    parts = [("Vector_Center", ("x_position", "y_position", "z_position"), 1),
             ("Vector_Axis", ("x_unit", "y_unit", "z_unit"), 2),
             ("Vector_Horizontal", ("x_pixel", "y_pixel", "z_pixel"), 3),
             ("Vector_Vertical", ("x_pixel", "y_pixel", "z_pixel"), 4),
             ("Vector_Optical", ("x_unit", "y_unit", "z_unit"), 5),
             ("Radial_Terms", ("c0", "c1", "c2"), 6),
             ("Entrance_Terms", ("c0", "c1", "c2"), 7)]
    model = "".join(_vec_xml(t, n, [float(v) for v in cm[f"MODEL_COMPONENT_{k}"]])
                    for t, n, k in parts
                    if f"MODEL_COMPONENT_{k}" in cm)
    if cm["MODEL_TYPE"] == "CAHVORE":
        model += (f"<geom:cahvore_model_type>{int(cm['MODEL_COMPONENT_8'])}"
                  f"</geom:cahvore_model_type><geom:cahvore_model_parameter>"
                  f"{cm['MODEL_COMPONENT_9']!r}</geom:cahvore_model_parameter>")
    rover = p.rover_frame
    index = "".join(f"<geom:Coordinate_Space_Index><geom:index_id>{k}</geom:index_id>"
                    f"<geom:index_value_number>{v}</geom:index_value_number>"
                    f"</geom:Coordinate_Space_Index>"
                    for k, v in zip(("SITE", "DRIVE", "POSE"), cm["REFERENCE_COORD_SYSTEM_INDEX"]))
    q = rover["ORIGIN_ROTATION_QUATERNION"]
    frame = cm["REFERENCE_COORD_SYSTEM_NAME"]
    scaling = ("" if p.scaling is None else
               f"<scaling_factor>{p.scaling[0]!r}</scaling_factor>"
               f"<value_offset>{p.scaling[1]!r}</value_offset>")
    xml = f"""<?xml version="1.0" encoding="UTF-8"?>
<Product_Observational xmlns="http://pds.nasa.gov/pds4/pds/v1"
    xmlns:geom="http://pds.nasa.gov/pds4/geom/v1" xmlns:img="http://pds.nasa.gov/pds4/img/v1">
  <Identification_Area>
    <logical_identifier>urn:nasa:pds:lunarviz_test:data:{product.stem.lower()}</logical_identifier>
    <version_id>1.0</version_id><title>lunarviz test copy</title>
    <information_model_version>1.15.0.0</information_model_version>
    <product_class>Product_Observational</product_class>
  </Identification_Area>
  <Observation_Area><Discipline_Area>
    <geom:Geometry><geom:Geometry_Lander>
      <geom:Camera_Model_Parameters>
        <geom:model_type>{cm["MODEL_TYPE"]}</geom:model_type>
        <geom:{cm["MODEL_TYPE"]}_Model>{model}</geom:{cm["MODEL_TYPE"]}_Model>
        <geom:Coordinate_Space_Reference><geom:Coordinate_Space_Indexed>
          <geom:coordinate_space_frame_type>{frame}</geom:coordinate_space_frame_type>
          {index}
        </geom:Coordinate_Space_Indexed></geom:Coordinate_Space_Reference>
      </geom:Camera_Model_Parameters>
      <geom:Coordinate_Space_Definition>
        <geom:Coordinate_Space_Present><geom:Coordinate_Space_Indexed>
          <geom:coordinate_space_frame_type>ROVER_NAV_FRAME</geom:coordinate_space_frame_type>
          {index}
        </geom:Coordinate_Space_Indexed></geom:Coordinate_Space_Present>
        {_vec_xml("Vector_Origin_Offset", ("x_position", "y_position", "z_position"),
                  rover["ORIGIN_OFFSET_VECTOR"])}
        {_vec_xml("Quaternion_Plus_Direction", ("qcos", "qsin1", "qsin2", "qsin3"), q)}
        <geom:Coordinate_Space_Reference><Local_Internal_Reference>
          <local_identifier_reference>SITE_FRAME_33</local_identifier_reference>
        </Local_Internal_Reference></geom:Coordinate_Space_Reference>
      </geom:Coordinate_Space_Definition>
    </geom:Geometry_Lander></geom:Geometry>
    <img:Imaging><img:Frame><img:frame_id>{(p.frame_id or "").title()}</img:frame_id></img:Frame>
    <img:Color_Filter_Array>
      <img:color_filter_array_state>{cfa_state}</img:color_filter_array_state>
      <img:color_filter_array_type>Bayer RGGB</img:color_filter_array_type>
    </img:Color_Filter_Array></img:Imaging>
  </Discipline_Area></Observation_Area>
  <File_Area_Observational>
    <File><file_name>{data_name}</file_name></File>
    <Array_2D_Image>
      <local_identifier>image</local_identifier>
      <offset unit="byte">{offset}</offset>
      <axes>2</axes><axis_index_order>Last Index Fastest</axis_index_order>
      <Element_Array><data_type>SignedMSB2</data_type>{scaling}</Element_Array>
      <Axis_Array><axis_name>Line</axis_name><elements>{shape[0]}</elements>
        <sequence_number>1</sequence_number></Axis_Array>
      <Axis_Array><axis_name>Sample</axis_name><elements>{shape[1]}</elements>
        <sequence_number>2</sequence_number></Axis_Array>
    </Array_2D_Image>
  </File_Area_Observational>
</Product_Observational>
"""
    dst.mkdir(parents=True, exist_ok=True)
    if window is None:
        shutil.copy(product, dst / product.name)
    else:
        (dst / data_name).write_bytes(cut.tobytes())
    out = dst / (product.stem + ".xml")
    out.write_text(xml)
    return out


def crop(product: Path, dst: Path, x0: int, y0: int, w: int, h: int) -> Path:
    """A crop of a product written as the committed copies were (make_copies.py: labels,
    camera model and FIRST_LINE/_SAMPLE updated)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    _make_copies().crop_product(product, dst, x0, y0, w, h)
    return dst


# ------------------------------------------------------------------- broken copies


def truncated(product: Path, dst: Path, fraction: float = 0.6) -> Path:
    """The product cut to ``fraction`` of its length (a download interrupted mid-way)."""
    data = product.read_bytes()
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def _edit_label(product: Path, dst: Path, edit) -> Path:
    """A copy whose attached label text is ``edit(label)``, padded back to its records."""
    label, rb, n = odl_label(product)
    new = edit(label).encode("latin-1")
    assert len(new) <= rb * n, "the edited label outgrew its records"
    data = product.read_bytes()
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(new.ljust(rb * n, b" ") + data[rb * n:])
    return dst


def pointer_past_end(product: Path, dst: Path) -> Path:
    """A copy whose ``^IMAGE`` points 10000 records on (past the end of the file)."""
    return _edit_label(product, dst, lambda t: re.sub(
        r"^(\^IMAGE\s*=\s*)(\d+)", lambda m: m.group(1) + str(int(m.group(2)) + 10000), t,
        count=1, flags=re.M))


def without_camera_model(product: Path, dst: Path) -> Path:
    """A copy whose PDS3 label has no GEOMETRIC_CAMERA_MODEL group (the VICAR header, which
    lunarviz does not read inside a PDS3 product, keeps its copy)."""
    return _edit_label(product, dst, lambda t: re.sub(
        r"^GROUP\s*=\s*GEOMETRIC_CAMERA_MODEL.*?^END_GROUP\s*=\s*GEOMETRIC_CAMERA_MODEL\s*$",
        "", t, count=1, flags=re.M | re.S))


def with_label_value(product: Path, dst: Path, key: str, value: str) -> Path:
    """A copy with the first ``KEY = ...`` of its label set to ``value`` (e.g.
    ``MODEL_COMPONENT_8`` = the CAHVORE linearity type)."""
    return _edit_label(product, dst, lambda t: re.sub(
        rf"^(\s*{re.escape(key)}\s*=\s*)([^\r\n]+)", lambda m: m.group(1) + value, t, count=1,
        flags=re.M))
