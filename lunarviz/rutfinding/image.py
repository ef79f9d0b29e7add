"""Rut extraction: from one grey image to a boolean rut mask.

Two cues (``RutConfig.cue``):

``"walls"`` (default)  a rut under a low sun is a band between a SHADOWED wall and a LIT wall;
    its floor may have the ground's albedo and texture (it does in ``lunarviz demo`` renders,
    where the paper's intensity chain finds nothing: IoU 0.0). See :func:`_walls_chain`.
    Measured against ``ground_truth/rut_mask.png`` (IoU): 0.91 / 0.90 / 0.88 (seeds 0-2, scale
    0.25, used for tuning), 0.90 (seed 7, scale 0.25), 0.90 (seed 11, scale 0.25, --distort),
    0.86 (seed 3, scale 0.5), 0.88 (seed 5, scale 1: precision 0.88, recall 0.998; 0.5 s).
    The shallowest (3 mm) segment casts almost no shadow; it is recovered by continuing the
    bands along their fitted edges (``RutConfig.extend_frac``); without that the IoUs are
    0.73-0.81. The excess is mostly the lit wall's outer edge and the berm beside it.
``"intensity"``  the paper's Fig. 4 chain, for ruts whose grey level differs from the ground
    (churned or compacted soil, tread marks). Real Perseverance tracks (NLF sol 670) inside a
    hand-set region of interest (the corner where they are): IoU 0.72 against the hand outline;
    over the whole frame it finds nothing there (IoU 0.00).
``"tracks"``  for real single rover frames (sky, horizon, rocks, rover hardware; no stereo):
    a no-surface mask (:func:`no_surface_mask`), then a search for long straight bands brighter
    or darker than BOTH their flanks, one after the other (:func:`_band_maps`,
    :func:`_best_band`), each snapped to the track's edges by the paper's PSO-Otsu threshold
    inside the band grown by its width. See :func:`_tracks_chain`. Measured over the WHOLE
    frame against outlines drawn by eye (``tests/data/real_frames/``; IoU, precision / recall):

    ================  ===========  ===============  =============  ===============  ============
    frame             before [1]_  tracks 12-16     tracks [2]_    grown [4]_       target
    ================  ===========  ===============  =============  ===============  ============
    NLF sol 670       0.00 / 0.00  0.579 (.96/.59)  0.712          0.865 (.93/.93)  0.85: met
    Spirit sol 1902   0.09 / 0.01  0.21 (.83/.21)   0.21           0.21 (.77/.23)   0.8: NOT met
    Spirit sol 1907   0.09 / 0.00  0.13 (.37/.17)   0.14           0.14 (.37/.19)   0.8: NOT met
    NRF sol 731       2.3 / 1.4 %  2.0 % claimed    0.0 % claimed  0.0 % claimed    none: met
    Spirit sol 1869   6.2 / 3.7 %  11.2 % claimed   0.0 % [3]_     0.0 % claimed    none: met
    ================  ===========  ===============  =============  ===============  ============

    NLF and NRF are Perseverance Navcam frames, the others Spirit's; sol 1902 has two tracks,
    sol 1907 bent, churned ones. "tracks 12-16": the tracks cue on 2026-12-16.

    .. [1] walls / intensity cues on the whole frame (IoU, or the share of a no-track frame
       claimed). Same numbers (to 0.01) on the full-size originals and on the half-size copies
       in ``tests/data/real_frames``; 0.7-1.5 s per frame. The defaults were chosen on these
       five frames (there is no held-out real frame), so expect less on others. What fails:
       the tracks are low-contrast bands (0.5-1 robust sigma) and only their straight parts
       are searched; a curved track is found in pieces or not at all (sol 1907's bend); the
       wide churned patch of sol 1902 is not a band; rover hardware is not masked (a solar
       panel passes as a bright band).
    .. [2] the mask continued into the 1 % border strip the band search leaves out
       (``track_to_border``: NLF 0.579 -> 0.712, its tracks run along the frame's edges;
       sol 1869 11.2 -> 11.6 %), and ``RutConfig(camera=...)`` with the frame's CAHV model
       (``lunarviz.rutfinding.groundview``; ``tests/data/real_frames/cameras.json``): bands whose ground
       lies beyond ``ortho_range_m`` (8 m) are rejected; NRF sol 731 sees no ground nearer than
       8.2 m (without the camera: 2.1 %). The other frames are the same with or without it.
       Also measured, and off by default because they are worse overall: the band search on
       the ground-plane (bird's-eye) view, ``ortho_search=True``: NLF 0.00 (wind ripples are
       long straight bands there too and the track corner is small), sol 1902 0.41, sol 1907
       0.00, sol 1869 18.6 %; with ``track_follow=True`` and ``track_max_contrast=1.5`` it
       follows sol 1907's bend (0.16) and gives sol 1902 0.32, NLF still 0.00. Following the
       image-space bands on the ground view (``track_follow=True`` alone): NLF 0.712,
       sol 1902 0.21, sol 1907 0.17, sol 1869 12.0 %. A rover-body box (deck and solar
       panels from the model) was tried for sol 1869 and dropped: a box does not fit the
       wings and masked the ground between them. Also tried and dropped (numbers NLF / 1902 /
       1907 / sol 1869 claimed): growing each band into adjacent smoother soil (0.745 / 0.23 /
       0.14 / 15.6 %: the solar panel is smooth too); a wider snap zone (0.69 / 0.26 / 0.17 /
       13.2 %); masking bright regions with a few-sided polygon outline as hardware (sol 1869
       10.3 %, the panels break up on their grid lines); judging ground-view bands by their
       tilt in the image (NLF stays 0.00: its tracks are a thin sliver at the edge of the
       ground view, where the near field is compressed).
    .. [3] 11.6 % before bands running beside long straight edges (LSD segments: a solar
       panel's rims) were rejected as rover hardware (``RutConfig.hardware_edge_*``,
       :func:`_edged_by_hardware`); the other four frames are unchanged by it. Also tried
       then and dropped (IoU NLF / 1902 / 1907, sol 1869 claimed): a tread-texture cue (the
       band search on oriented Gabor energy, wavelength 4 px at 512 px, over its mean;
       ``cv2.getGaborKernel``, 8 orientations) added to the intensity bands: 0.742 / 0.222 /
       0.154, 11.6 % before the hardware test, but the NLF gain came from the filters ringing at
       the frame's edge; with the ground eroded by their reach 0.712 / 0.212 / 0.143, 0.0 %
       (unchanged), wavelength 3 or 6 px and 2 % smoothing 0.712 / 0.217 or 0.198 / 0.143,
       1.4 or 1.0 %; structure-tensor coherence instead: NLF 0.18-0.71, sol 1869 +4-10 %. The
       tread marks (about 3-4 px apart on the half-size copies) are at the limit of what the
       512 px working image resolves. Narrower bands (0.012 of the diagonal): sol 1907 0.00.
    .. [4] (2026-12-23) each kept band grown into the smooth soil beside it and the gaps the
       frame's edge cuts open filled (``RutConfig.track_grow``, :func:`grow_smooth`; texture
       on the frame at up to 1024 px, finer than the band search): NLF 0.712 -> 0.865 (the
       full-size original 0.870; the smooth growth alone 0.791, the gap filling alone 0.744),
       the second track at the right border and the cleat marks the frame cuts are now in the
       mask. Spirit unchanged (sol 1902 precision 0.84 -> 0.77). The no-track frames have no
       band since the hardware and far-field tests, so nothing grows there (without the camera
       model NRF sol 731's far-field band grows, 2.1 -> 2.6 %). The earlier smoother-soil
       growth ([2]_: 0.745, sol 1869 15.6 %) grew at the 512 px grid, with no gap filling, from
       the solar panel's band, which is now rejected. NLF 0.846-0.871 over a texture threshold
       of 0.5-1.5 sigma, a reach of 0.3-1 band width or a 512 px grid: chosen on these frames,
       the margin over the target is thin. Tried then and dropped (IoU NLF / 1902 / 1907):
       GrabCut seeded by the bands on (flattened grey, texture, smoothed grey): 0.43 / 0.12 /
       0.10 (it drops the tread marks, textured like the ground); the band search also on
       a bright-ridge map (``skimage.filters.sato``, sigmas 4-11 px at 512 px): 0.865 / 0.197
       / 0.143 (sol 1902's right track found narrower and longer, sol 1907's bend not found;
       with ``track_min_score`` 0.1 NLF falls to 0.23 and sol 1869 claims 6 %); keeping
       near-vertical bands at the left / right border (``hugs``): sol 1902 0.10, sol 1907
       0.18 (they are the vignetting's residue, not the border tracks).

Stages of the intensity chain (each kept as a uint8 image in :attr:`RutMask.stages`, in this
order, so the pipeline can save them in ``output/debug/``):

``gray``        the input as 8-bit grey (colour averaged to grey, 16-bit scaled by its maximum).
``flattened``   optional illumination flattening (grey divided by a heavy Gaussian blur of itself);
                not in the paper, off when ``RutConfig.flatten_sigma_frac`` is 0.
``equalized``   histogram equalisation (``cv2.equalizeHist``), the paper's Fig. 4(a).
``oriented``    the equalised image turned so that the rut is BRIGHT (inverted when the rut is
                darker than the ground). The morphology below then works as in the paper: closing
                removes small dark shadows inside the rut, dilation removes the "black holes" left.
``closed``      grey closing (``cv2.morphologyEx(MORPH_CLOSE)``), Fig. 4(b).
``dilated``     grey dilation (``cv2.dilate``), Fig. 4(c).
``blurred``     optional Gaussian low-pass of ``dilated`` (``RutConfig.blur_frac``; not in the
                paper).
``threshold``   ``blurred > t`` with t maximising Otsu's between-class variance, found by particle
                swarm optimisation (:func:`pso_otsu_threshold`, 50 iterations), Fig. 4(d).
``smoothed``    Gaussian smoothing of the binary image, Fig. 4(e).
``binary``      re-binarised at half level (Fig. 4(h)).
``filled``      holes filled (``scipy.ndimage.binary_fill_holes``), Fig. 4(i).
``components``  every connected component (``cv2.connectedComponentsWithStats``): kept ones 255,
                dropped ones (rocks, craters, small or compact blobs) 96.
``mask``        the final rut mask, Fig. 4(j).

The walls cue keeps the same frame (gray, flattened, equalized, threshold, smoothed, binary,
filled, components, mask) with ``shadow``, ``lit``, ``walls`` (both: shadow 255, lit 127) and
``bridged`` in between, and ``extended`` (bands continued along their fitted edges, see
``RutConfig.extend_frac``) before ``mask``.

Polarity (intensity cue): on real frames the churned soil of a track may be brighter or darker
than the ground. ``RutConfig.polarity`` is ``"dark"``, ``"bright"`` or ``"auto"`` (run both and
keep the one whose kept components score higher, see :func:`extract_rut`).

Stages of the tracks cue: ``gray``, ``surface``, ``flattened``, ``equalized``, ``bands``
(the straight bands found: kept 255, rejected 96), ``refined``, ``components``, ``grown``
(what :func:`grow_smooth` added; only when a band was kept), ``mask``.

Caveat (walls and intensity cues): on textured ground an equalised histogram is flat, so Otsu's
threshold of it is close to a median split; the intensity chain therefore works when the rut
covers a good part of the image or of ``RutConfig.roi``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy import ndimage

from ..errors import InputError
from .groundview import CameraModel, ground_range, ortho_maps

log = logging.getLogger(__name__)

POLARITIES = ("dark", "bright", "auto")
CUES = ("intensity", "walls", "tracks")


@dataclass(frozen=True)
class RutConfig:
    """Parameters of the rut extraction (defaults follow the paper where it gives a value).

    Attributes:
        polarity: ``"dark"`` (rut darker than the ground), ``"bright"`` or ``"auto"``
            (cue ``"intensity"`` only).
        cue: ``"intensity"`` (the paper's chain: the rut differs from the ground in grey
            level), ``"walls"`` (a rut under a low sun is a band between a shadowed wall and a
            lit wall; see :func:`_walls_chain`) or ``"tracks"`` (real single rover frames with
            sky, hardware and rocks; see :func:`_tracks_chain`).
        wall_z: walls cue: a pixel is shadow when its flattened grey value is more than
            ``wall_z`` robust standard deviations (1.4826 MAD) below the median, lit when more
            than ``wall_z`` above.
        wall_min_length_frac: walls cue: shadow / lit components shorter than this fraction of
            the diagonal (specks, crater and rock shadows) are not walls.
        max_width_frac: walls cue: largest rut width along an image row, fraction of the image
            width (a shadow and a lit wall farther apart than this are not one rut).
        bridge_frac: walls cue: closing kernel (fraction of the diagonal) applied to the paired
            bands to bridge rows where a wall fades out.
        wall_smooth_frac: walls cue: sigma (fraction of the diagonal) of the oriented smoothing
            along candidate wall directions before the z thresholds (0 disables).
        wall_angles: walls cue: number of smoothing directions over 180 degrees.
        extend_frac: walls cue: a kept band that stops inside the image (a shallow segment whose
            walls cast no shadow) is extended along its fitted straight edges by at most this
            fraction of its own length (0 disables). Straight ruts on a plane image as bands with
            straight edges, so the fit is exact for them; only long (>= 40 % of the image) and
            straight bands are extended, curved tracks are left as found.
        wall_close_frac, wall_dilate_frac: walls cue: the paper's closing and dilation kernels
            (fraction of the diagonal) applied to the shadow and lit maps.
        flatten_sigma_frac: sigma of the illumination-flattening blur as a fraction of the image
            diagonal; 0 disables it (the paper does not flatten). The walls cue uses 0.03 and
            the tracks cue 0.08 when it is 0.
        close_frac: side of the (elliptic) closing kernel as a fraction of the image diagonal.
        dilate_frac: side of the dilation kernel as a fraction of the image diagonal.
        blur_frac: sigma of a Gaussian low-pass applied to the dilated image BEFORE the threshold,
            as a fraction of the diagonal (not in the paper; 0 disables). On textured real
            ground it suppresses grain-scale texture so the histogram shows the rut as its own
            mode (an equalised histogram is flat, so Otsu on it alone is a median split).
        pso_iterations: PSO iterations (the paper: 50).
        pso_particles: PSO swarm size.
        smooth_sigma_frac: sigma of the Gaussian smoothing of the binary image (fraction of the
            diagonal).
        min_area_frac: smallest kept component, as a fraction of the image area.
        max_area_frac: largest kept component; a component covering more than this is the
            ground itself (the threshold split the ground, not a rut) and is dropped.
        min_elongation: smallest kept ratio of the principal axes (major / minor, from second
            moments); rocks and craters are compact (~1-2), wheel tracks are long bands.
        min_length_frac: smallest kept major-axis length (4 sigma along the principal axis) as a
            fraction of the image diagonal.
        max_components: keep at most this many components (best score first; a rover leaves
            two tracks).
        roi: optional (x0, y0, x1, y1) pixel box (full-resolution pixels); outside it the mask
            is False and the threshold is computed from the pixels inside only.
        work_px: the chain runs on the image downscaled (``cv2.INTER_AREA``) so that its longer
            side is at most this many pixels; the mask is scaled back up. Every ``*_frac``
            parameter is relative to the image size, so the result barely depends on it; it
            bounds the run time (a 2592 x 1944 frame runs at 1024 x 768). 0 disables.
        sky_texture_frac: tracks cue, no-surface mask: a pixel is smooth (sky) when its
            fine-scale texture is below this fraction of the median texture of the frame's lower
            half; the smooth region touching the top edge is the sky.
        black_frac: tracks cue: pixels darker than this fraction of the median grey level,
            connected to the image border, are no surface (vignetted corners, black wedges).
        horizon_frac: tracks cue: the sky mask is grown downward by this fraction of the
            diagonal (the horizon line and the far field right below it).
        track_poly_degree: tracks cue: degree of the (x, y) polynomial fitted to the log grey
            level and removed (vignetting, sun gradient); 0 disables.
        track_widths: tracks cue: band widths searched, fractions of the diagonal.
        track_angles: tracks cue: band directions searched over 180 degrees.
        track_min_tilt_deg: tracks cue: directions closer than this to horizontal are not
            searched (the far field's ridges and the horizon are horizontal bands; a track
            crossing the view straight in front of the camera would be missed).
        track_window_frac: tracks cue: length of the short window over which a band's contrast
            with its flanks is measured (fraction of the diagonal).
        track_clip: tracks cue: the flattened image is clipped at +- this many robust standard
            deviations (a rock weighs no more than soil).
        track_bias: tracks cue: subtracted from the band contrast z of every window along a
            band; a band must stay above it on average to grow (noise drifts negative).
        track_near_frac: tracks cue: a band must reach the bottom ``track_near_frac`` of the
            frame (where a rover sees its own tracks).
        track_min_score: tracks cue: the search stops when the best band's score (sum of
            ``z - track_bias`` along it, in pixels, / diagonal) is below this.
        track_max_contrast: tracks cue: a band whose mean contrast with the ground is above
            this many robust standard deviations is rejected (measured: disturbed soil 0.5-1.0,
            rover hardware, deep shadows and bright patches 1.0-2.1; the ranges touch).
        track_max_rejects: tracks cue: at most this many rejected bands before the search stops.
        track_work_px: tracks cue: like ``work_px``, for this cue (the band search is the
            costly part; 512 px keeps it under 2 s per frame).
        camera: tracks cue: the frame's camera model (:class:`lunarviz.rutfinding.groundview.CameraModel`,
            in pixels of the image given to :func:`extract_rut`), or None. With it, a band whose
            ground points lie (median) farther than ``ortho_range_m`` from the camera is rejected
            (far field: not a track the rover is measuring), and ``ortho_search`` is possible.
        wheel_width_m: tracks cue with ``ortho_search``: the rover's wheel width; the band
            widths searched are it times ``track_width_factors`` (0: ``track_widths``).
        track_width_factors: see ``wheel_width_m``.
        ortho_range_m: tracks cue with ``camera``: farthest ground (horizontal metres) where a
            band may lie; also the extent of the ground-plane view.
        ortho_px: tracks cue, ``ortho_search``: largest side of the ground-plane view (pixels).
        ortho_search: tracks cue with ``camera``: search the bands on the bird's-eye view of
            the ground (:func:`lunarviz.rutfinding.groundview.ortho_maps`; a track has one width there)
            instead of the image, and map the mask back. Measured worse on the real frames
            (NLF 0.00, Spirit sol 1902 0.41, sol 1907 0.00, sol 1869 18.6 % claimed), so off.
        track_follow: tracks cue: continue each kept band past its ends along a curving
            track (:func:`_follow`; on the ground-plane view when ``camera`` is given). Off:
            measured +0.03 on sol 1907, -0.01 on sol 1902 (precision 0.84 -> 0.70), sol 1869
            0.0 % claimed with the hardware-edge test (+0.4 % without it).
        track_to_border: tracks cue: continue the mask into the border strip (1 % of the
            diagonal) that the band search leaves out, by replicating its inner edge.
        follow_min_z, follow_turn_deg: ``track_follow``: the weakest bar contrast (robust
            sigma of the flattened image) followed, and the largest turn per half-width step.
        hardware_edge_frac, hardware_edge_deg, hardware_edge_cover: tracks cue: rover
            hardware. A band is rejected when straight edges (LSD segments at least
            ``hardware_edge_frac`` of the diagonal long, on the ground) within
            ``hardware_edge_deg`` of its direction run beside it (within its width) over at
            least ``hardware_edge_cover`` of its length: the rims of solar panels and decks are
            straight, soil and tracks are not (:func:`_edged_by_hardware`). Measured: Spirit
            sol 1869 (solar panels) 11.6 % -> 0.0 % claimed, the other four frames unchanged;
            with 15 deg 2.2 % (a band across a panel's side rim, 19 deg off), 20-30 deg 0-2.2 %,
            length 0.03-0.04 the same, 0.06 11.6 %; cover 0.15-0.3 the same, 0.5 4.3 %. Chosen
            on these frames (no held-out real frame); 0 for the length turns it off.
        track_grow, track_grow_px, track_grow_z, track_grow_dist: tracks cue: grow the kept
            bands into the smooth soil beside them (:func:`grow_smooth`): wheels press the
            pebbles of the ground into a smoother surface, so a pixel connected to a kept band,
            within ``track_grow_dist`` times the band's width of it, whose fine-scale texture is
            more than ``track_grow_z`` robust standard deviations below the ground's (computed
            on the frame at up to ``track_grow_px`` pixels, finer than the band search) joins
            the mask. Seeded by the bands only: a frame with no kept band gains nothing.
    """

    polarity: str = "dark"
    cue: str = "walls"
    wall_z: float = 3.5
    wall_min_length_frac: float = 0.05
    max_width_frac: float = 0.12
    bridge_frac: float = 0.04
    wall_smooth_frac: float = 0.02
    extend_frac: float = 0.5
    wall_angles: int = 18
    wall_close_frac: float = 0.008
    wall_dilate_frac: float = 0.004
    flatten_sigma_frac: float = 0.0
    close_frac: float = 0.004
    dilate_frac: float = 0.002
    blur_frac: float = 0.004
    pso_iterations: int = 50
    pso_particles: int = 16
    smooth_sigma_frac: float = 0.003
    min_area_frac: float = 0.002
    max_area_frac: float = 0.6
    min_elongation: float = 2.0
    min_length_frac: float = 0.08
    max_components: int = 2
    roi: tuple[int, int, int, int] | None = None
    work_px: int = 1024
    sky_texture_frac: float = 0.25
    black_frac: float = 0.25
    horizon_frac: float = 0.03
    track_poly_degree: int = 4
    track_widths: tuple[float, ...] = (0.02, 0.035, 0.06, 0.1)
    track_angles: int = 36
    track_min_tilt_deg: float = 15.0
    track_window_frac: float = 0.03
    track_clip: float = 2.5
    track_bias: float = 0.7
    track_near_frac: float = 0.4
    track_min_score: float = 0.2
    track_max_contrast: float = 1.2
    track_max_rejects: int = 4
    track_work_px: int = 512
    camera: CameraModel | None = None
    wheel_width_m: float = 0.0
    track_width_factors: tuple[float, ...] = (0.7, 1.0, 1.5, 2.2)
    ortho_range_m: float = 8.0
    ortho_px: int = 512
    ortho_search: bool = False
    track_follow: bool = False
    track_to_border: bool = True
    follow_min_z: float = 0.3
    follow_turn_deg: float = 20.0
    hardware_edge_frac: float = 0.04
    hardware_edge_deg: float = 25.0
    hardware_edge_cover: float = 0.3
    track_grow: bool = True
    track_grow_px: int = 1024
    track_grow_z: float = 1.0
    track_grow_dist: float = 0.5


@dataclass(frozen=True)
class RutMask:
    """Result of :func:`extract_rut`.

    Attributes:
        mask: (H, W) bool, True on the rut.
        threshold: the PSO/Otsu threshold t (0-255) applied to the ``dilated`` stage
            (foreground = ``dilated > t``).
        polarity: ``"dark"`` or ``"bright"``: the polarity used (resolved when ``"auto"``).
        stages: stage name -> (h, w) uint8 image, in processing order (see the module docstring),
            at the WORKING resolution (``RutConfig.work_px``; equal to H, W for small images).
        component_stats: (k, 6) float (working-resolution pixels), one row per component of
            the ``filled`` stage (tracks cue: one row per band found, elongation = length /
            width): area_px, elongation, length_px, cx, cy, kept (1.0 / 0.0).
        score: sum over kept components of area_px * min(elongation, 10) (tracks cue: sum of
            the kept bands' scores, see :func:`_best_band`); 0 when none kept.
    """

    mask: np.ndarray
    threshold: int
    polarity: str
    stages: dict[str, np.ndarray] = field(repr=False)
    component_stats: np.ndarray = field(repr=False)
    score: float = 0.0


# --------------------------------------------------------------------------- Otsu + PSO


def between_class_variance(hist: np.ndarray) -> np.ndarray:
    """Otsu's between-class variance for every threshold.

    Args:
        hist: (256,) counts of grey levels.

    Returns:
        (256,) float: value t is the variance of classes ``[0..t]`` and ``[t+1..255]``
        (the convention of ``cv2.threshold(..., THRESH_OTSU)``: foreground is ``> t``).
    """
    p = np.asarray(hist, dtype=np.float64).ravel()
    p = p / max(p.sum(), 1.0)
    levels = np.arange(p.size, dtype=np.float64)
    w0 = np.cumsum(p)
    mu_t = np.cumsum(p * levels)
    mu = mu_t[-1]
    w1 = 1.0 - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        sb = (mu * w0 - mu_t) ** 2 / (w0 * w1)
    sb[~np.isfinite(sb)] = 0.0
    sb[(w0 <= 0) | (w1 <= 1e-12)] = 0.0
    return sb


def pso_otsu_threshold(
    image: np.ndarray,
    mask: np.ndarray | None = None,
    iterations: int = 50,
    particles: int = 16,
    rng: np.random.Generator | int | None = 0,
) -> int:
    """Threshold maximising Otsu's between-class variance, found by particle swarm optimisation.

    Written by hand: none of numpy/scipy/OpenCV/Open3D has a PSO, and the paper finds its
    threshold this way (50 iterations). A standard global-best PSO (inertia 0.72, cognitive and
    social weights 1.49) over the continuous range [0, 255]; a particle's fitness is the
    between-class variance at ``floor(x)`` (see :func:`between_class_variance`). On a 1-D
    256-level problem an exhaustive scan (``cv2.threshold(..., THRESH_OTSU)``) gives the same
    optimum; tests check that.

    Args:
        image: (H, W) uint8.
        mask: optional (H, W) bool: only these pixels enter the histogram.
        iterations: PSO iterations.
        particles: swarm size.
        rng: seed or generator.

    Returns:
        The integer threshold t; foreground is ``image > t``.
    """
    rng = np.random.default_rng(rng)
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise InputError(
            f"pso_otsu_threshold: expected a 2-D uint8 image, got {img.dtype} {img.shape}")
    m = None if mask is None else np.asarray(mask, dtype=np.uint8)
    hist = cv2.calcHist([img], [0], m, [256], [0, 256]).ravel()
    fitness_table = between_class_variance(hist)

    def fitness(x: np.ndarray) -> np.ndarray:
        return fitness_table[np.clip(np.floor(x), 0, 255).astype(np.int64)]

    w, c1, c2 = 0.72, 1.49, 1.49
    x = rng.uniform(0.0, 256.0, particles)
    v = rng.uniform(-32.0, 32.0, particles)
    pbest, pbest_f = x.copy(), fitness(x)
    g = int(np.argmax(pbest_f))
    gbest, gbest_f = pbest[g], pbest_f[g]
    for _ in range(int(iterations)):
        r1, r2 = rng.random(particles), rng.random(particles)
        v = w * v + c1 * r1 * (pbest - x) + c2 * r2 * (gbest - x)
        v = np.clip(v, -64.0, 64.0)
        x = np.clip(x + v, 0.0, 255.999)
        f = fitness(x)
        better = f > pbest_f
        pbest[better], pbest_f[better] = x[better], f[better]
        g = int(np.argmax(pbest_f))
        if pbest_f[g] > gbest_f:
            gbest, gbest_f = pbest[g], pbest_f[g]
    return int(np.floor(gbest))


# --------------------------------------------------------------------------- helpers


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3|4) image of any integer/float type -> (H, W) uint8 grey.

    Colour is converted with ``cv2.cvtColor`` (BGR order, as OpenCV reads files); 16-bit or
    float images are scaled so that their maximum maps to 255.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise InputError(f"expected a grey or colour image, got an array of shape {img.shape}")
    if img.dtype == np.uint8:
        return img
    f = img.astype(np.float64)
    if not np.all(np.isfinite(f)):
        f = np.nan_to_num(f)
    top = f.max()
    if top <= 0:
        return np.zeros(img.shape, np.uint8)
    return np.clip(np.round(f * (255.0 / top)), 0, 255).astype(np.uint8)


def _odd(n: float) -> int:
    k = max(1, int(round(n)))
    return k if k % 2 == 1 else k + 1


def margin(mask: np.ndarray, px: float) -> np.ndarray:
    """The ground margin around a rut: pixels within ``px`` of the mask but not in it.

    Args:
        mask: (H, W) bool rut mask.
        px: margin width in pixels (Euclidean distance, ``cv2.distanceTransform``).

    Returns:
        (H, W) bool, True on the ring ``0 < distance(pixel, mask) <= px``.
    """
    m = np.asarray(mask, dtype=bool)
    if px <= 0 or not m.any():
        return np.zeros_like(m)
    dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5)
    return (~m) & (dist <= float(px))


def component_table(binary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Connected components of a binary image with their shape statistics.

    Args:
        binary: (H, W) bool.

    Returns:
        labels (H, W) int32 (0 = background) and stats (k, 5) float for labels 1..k:
        area_px, elongation (major/minor principal-axis ratio, from second moments),
        length_px (4 sigma along the major axis), cx, cy.
    """
    n, labels, stats, cent = cv2.connectedComponentsWithStats(
        binary.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    k = n - 1
    if k <= 0:
        return labels, np.zeros((0, 5))
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    area = np.bincount(lab, minlength=n).astype(np.float64)
    sx = np.bincount(lab, xs, n)
    sy = np.bincount(lab, ys, n)
    mx, my = sx / np.maximum(area, 1), sy / np.maximum(area, 1)
    dx, dy = xs - mx[lab], ys - my[lab]
    cxx = np.bincount(lab, dx * dx, n) / np.maximum(area, 1) + 1.0 / 12
    cyy = np.bincount(lab, dy * dy, n) / np.maximum(area, 1) + 1.0 / 12
    cxy = np.bincount(lab, dx * dy, n) / np.maximum(area, 1)
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 1e-12)
    elong = np.sqrt(l1 / l2)
    length = 4.0 * np.sqrt(l1)
    out = np.stack([area, elong, length, mx, my], axis=1)[1:]
    return labels, out


# --------------------------------------------------------------------------- the chain


def _select(filled: np.ndarray, stages: dict, cfg: RutConfig, t: int, polarity: str) -> RutMask:
    """Connected components of the filled binary image: keep the long, elongated, large ones
    (the ruts), drop rocks, craters and the ground itself."""
    h, w = filled.shape
    diag = float(np.hypot(h, w))
    labels, comp = component_table(filled)
    area_ok = (comp[:, 0] >= cfg.min_area_frac * h * w) & (comp[:, 0] <= cfg.max_area_frac * h * w)
    shape_ok = (comp[:, 1] >= cfg.min_elongation) & (comp[:, 2] >= cfg.min_length_frac * diag)
    ok = area_ok & shape_ok
    score = comp[:, 0] * np.minimum(comp[:, 1], 10.0) if len(comp) else np.zeros(0)
    order = np.argsort(-np.where(ok, score, -1.0))
    keep = np.zeros(len(comp), bool)
    keep[order[: cfg.max_components]] = True
    keep &= ok
    keep_lut = np.concatenate([[False], keep])
    mask = keep_lut[labels]
    comp_img = np.where(labels > 0, 96, 0).astype(np.uint8)
    comp_img[mask] = 255
    stages["components"] = comp_img
    stages["mask"] = mask.astype(np.uint8) * 255
    stats = np.column_stack([comp, keep.astype(np.float64)]) if len(comp) else np.zeros((0, 6))
    total = float(score[keep].sum()) if len(comp) else 0.0
    return RutMask(mask, int(t), polarity, stages, stats, total)


def _chain(gray: np.ndarray, polarity: str, cfg: RutConfig, rng) -> RutMask:
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    stages: dict[str, np.ndarray] = {"gray": gray}
    roi_mask = None
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        x0, x1 = max(0, min(x0, x1)), min(w, max(x0, x1))
        y0, y1 = max(0, min(y0, y1)), min(h, max(y0, y1))
        if x1 - x0 < 2 or y1 - y0 < 2:
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
        roi_mask = np.zeros((h, w), bool)
        roi_mask[y0:y1, x0:x1] = True

    img = gray
    if cfg.flatten_sigma_frac > 0:
        # Not in the paper: divide out the slow illumination gradient (sun, vignetting) so one
        # global threshold can separate a rut from the ground everywhere in the frame.
        s = cfg.flatten_sigma_frac * diag
        bg = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), s)
        ratio = gray.astype(np.float32) / np.maximum(bg, 1.0)
        img = cv2.normalize(ratio, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    stages["flattened"] = img

    if roi_mask is None:
        eq = cv2.equalizeHist(img)
    else:
        # Equalise with the histogram of the ROI only (a lookup table built from it).
        hist = np.bincount(img[roi_mask], minlength=256).astype(np.float64)
        cdf = np.cumsum(hist)
        cdf_min = cdf[np.nonzero(hist)[0][0]]
        lut = np.clip(np.round((cdf - cdf_min) / max(cdf[-1] - cdf_min, 1) * 255), 0, 255)
        eq = lut.astype(np.uint8)[img]
    stages["equalized"] = eq
    oriented = 255 - eq if polarity == "dark" else eq
    stages["oriented"] = oriented

    kc = _odd(cfg.close_frac * diag)
    kd = _odd(cfg.dilate_frac * diag)
    closed = cv2.morphologyEx(oriented, cv2.MORPH_CLOSE,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc)))
    stages["closed"] = closed
    dilated = cv2.dilate(closed, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd)))
    stages["dilated"] = dilated
    if cfg.blur_frac > 0:
        dilated = cv2.GaussianBlur(dilated, (0, 0), cfg.blur_frac * diag)
    stages["blurred"] = dilated

    t = pso_otsu_threshold(dilated, roi_mask, cfg.pso_iterations, cfg.pso_particles, rng)
    fg = dilated > t
    if roi_mask is not None:
        fg &= roi_mask
    stages["threshold"] = fg.astype(np.uint8) * 255

    ss = max(cfg.smooth_sigma_frac * diag, 0.3)
    smooth = cv2.GaussianBlur(stages["threshold"], (0, 0), ss)
    stages["smoothed"] = smooth
    binary = smooth >= 128
    stages["binary"] = binary.astype(np.uint8) * 255
    filled = ndimage.binary_fill_holes(binary)
    stages["filled"] = filled.astype(np.uint8) * 255

    return _select(filled, stages, cfg, int(t), polarity)


def _between(a: np.ndarray, b: np.ndarray, wmax: int) -> np.ndarray:
    """Pixels lying, along their row, between an ``a`` pixel on the left and a ``b`` pixel on
    the right at most ``wmax`` apart (both included). (H, W) bool -> (H, W) bool."""
    h, w = a.shape
    idx = np.broadcast_to(np.arange(w), (h, w))
    last_a = np.maximum.accumulate(np.where(a, idx, -10 * w), axis=1)
    next_b = np.minimum.accumulate(np.where(b, idx, 20 * w)[:, ::-1], axis=1)[:, ::-1]
    return (next_b - last_a <= wmax) & (last_a >= 0) & (next_b < w)


def _line_kernel(sigma: float, angle_deg: float) -> np.ndarray:
    """A 1-D Gaussian of ``sigma`` px laid along ``angle_deg`` (0 = along image rows)."""
    half = int(np.ceil(2.5 * sigma))
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    t = np.arange(-half, half + 1, dtype=np.float64)
    a = np.deg2rad(angle_deg)
    xs, ys = half + t * np.cos(a), half + t * np.sin(a)
    wts = np.exp(-0.5 * (t / sigma) ** 2)
    # bilinear splat of each tap so that every angle has the same total weight
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, wv in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = np.clip(x0 + dx, 0, 2 * half), np.clip(y0 + dy, 0, 2 * half)
        np.add.at(k, (yi, xi), (wts * wv).astype(np.float32))
    return k / k.sum()


def _oriented_z(img: np.ndarray, sigma: float, n_angles: int) -> tuple[np.ndarray, np.ndarray]:
    """Robust z-scores of ``img`` smoothed along ``n_angles`` directions (an oriented filter bank,
    ``cv2.filter2D``); returns the per-pixel minimum and maximum over the directions. Smoothing
    ALONG a wall averages the ground texture away and keeps the wall's contrast, so faint walls
    of shallow ruts stand out. For speed the bank runs at half resolution when sigma > 20 px
    (the z maps are scaled back up linearly)."""
    h, w = img.shape
    src = img
    if sigma > 20:
        src = cv2.resize(img, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
        sigma = sigma / 2
    zmin = np.full(src.shape, np.inf, np.float32)
    zmax = np.full(src.shape, -np.inf, np.float32)
    for ang in np.arange(n_angles) * (180.0 / n_angles):
        f = cv2.filter2D(src, cv2.CV_32F, _line_kernel(sigma, ang), borderType=cv2.BORDER_REFLECT)
        sub = f[::2, ::2]
        med = float(np.median(sub))
        mad = 1.4826 * float(np.median(np.abs(sub - med))) + 1e-9
        z = (f - med) / mad
        np.minimum(zmin, z, out=zmin)
        np.maximum(zmax, z, out=zmax)
    if src is not img:
        zmin = cv2.resize(zmin, (w, h), interpolation=cv2.INTER_LINEAR)
        zmax = cv2.resize(zmax, (w, h), interpolation=cv2.INTER_LINEAR)
    return zmin, zmax


def _big_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with a large sigma, computed on a 4x smaller image (the result is smooth at
    that scale anyway) and scaled back up."""
    h, w = img.shape
    if sigma < 16 or min(h, w) < 64:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    small = cv2.resize(img, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / 4)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _walls_chain(gray: np.ndarray, cfg: RutConfig, rng) -> RutMask:
    """The walls cue: a rut seen under a low sun is a band whose one wall is in shadow and
    whose other wall is lit; the floor itself may look like the ground (same albedo texture).

    Stages: ``gray``; ``flattened`` (grey / Gaussian blur, removes albedo patches larger than the
    rut); ``equalized`` (the paper's histogram equalisation, for display and the PSO-Otsu value
    reported); ``shadow``, ``lit`` (robust z thresholds of the grey level smoothed ALONG each of
    ``wall_angles`` directions — an oriented filter bank, so faint walls of shallow ruts stand out
    of the texture — then the paper's closing and dilation of each map, then only long
    components: walls); ``walls`` (both maps); ``threshold`` (pixels between a lit and a shadowed
    wall along a row, at most ``max_width_frac`` apart; both orders — shadow on the left or on
    the right of the lit wall, which depends on the sun — are tried and the one whose components
    score higher wins); ``bridged`` (closing across rows where a wall fades); then the paper's
    ``smoothed``, ``binary``, ``filled``, ``components`` and ``mask``.

    Written here (no library segments ruts). The PSO-Otsu threshold of the equalised image is
    still computed and returned as ``RutMask.threshold`` for the record, but on textured ground
    an equalised histogram is flat, so Otsu alone is a median split and cannot isolate a thin
    band; the robust z thresholds replace it in this cue.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    stages: dict[str, np.ndarray] = {"gray": gray}
    sig = max(cfg.flatten_sigma_frac, 0.0) or 0.03
    bg = _big_blur(gray.astype(np.float32), sig * diag)
    ratio = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0) / np.maximum(bg, 1.0)
    lo, hi = np.percentile(ratio, [0.5, 99.5])
    stages["flattened"] = np.clip((ratio - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    eq = cv2.equalizeHist(stages["flattened"])
    stages["equalized"] = eq
    t = pso_otsu_threshold(eq, None, cfg.pso_iterations, cfg.pso_particles, rng)
    if cfg.wall_smooth_frac > 0:
        zmin, zmax = _oriented_z(ratio, cfg.wall_smooth_frac * diag, cfg.wall_angles)
    else:
        med = float(np.median(ratio))
        mad = 1.4826 * float(np.median(np.abs(ratio - med))) + 1e-9
        zmin = zmax = (ratio - med) / mad
    kc = _odd(cfg.wall_close_frac * diag)
    kd = _odd(cfg.wall_dilate_frac * diag)
    ker_c = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc))
    ker_d = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd))

    def walls(m: np.ndarray, name: str) -> np.ndarray:
        m8 = m.astype(np.uint8) * 255
        m8 = cv2.morphologyEx(m8, cv2.MORPH_CLOSE, ker_c)
        m8 = cv2.dilate(m8, ker_d)
        labels, comp = component_table(m8 > 0)
        ok = comp[:, 2] >= cfg.wall_min_length_frac * diag if len(comp) else np.zeros(0, bool)
        out = np.concatenate([[False], ok])[labels]
        stages[name] = out.astype(np.uint8) * 255
        return out

    inside = np.ones((h, w), bool)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        inside[:] = False
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        if not inside.any():
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
    shadow = walls((zmin < -cfg.wall_z) & inside, "shadow")
    lit = walls((zmax > cfg.wall_z) & inside, "lit")
    stages["walls"] = np.maximum(stages["shadow"], stages["lit"] // 2)  # shadow 255, lit 127
    wmax = max(2, int(round(cfg.max_width_frac * w)))
    cands = [_between(lit, shadow, wmax), _between(shadow, lit, wmax)]

    results = []
    for fg in cands:
        st = dict(stages)
        st["threshold"] = fg.astype(np.uint8) * 255
        # bridge short breaks along the rut (a wall fading out for a few rows)
        kb = _odd(cfg.bridge_frac * diag)
        st["bridged"] = cv2.morphologyEx(st["threshold"], cv2.MORPH_CLOSE,
                                         cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kb, kb)))
        ss = max(cfg.smooth_sigma_frac * diag, 0.3)
        st["smoothed"] = cv2.GaussianBlur(st["bridged"], (0, 0), ss)
        binary = st["smoothed"] >= 128
        st["binary"] = binary.astype(np.uint8) * 255
        filled = ndimage.binary_fill_holes(binary)
        st["filled"] = filled.astype(np.uint8) * 255
        results.append(_select(filled, st, cfg, int(t), "walls"))
    # the right pairing order (shadow left of the lit wall, or right of it: depends on the sun)
    # finds the ruts; the other one only finds scraps (or the ground between two ruts)
    best = max(results, key=lambda r: r.score)
    log.info("rut walls cue: pairing scores %.0f / %.0f", results[0].score, results[1].score)
    if cfg.extend_frac > 0 and best.mask.any():
        ext = _extend_bands(best.mask, cfg.extend_frac)
        st = {k: v for k, v in best.stages.items() if k != "mask"}
        st["extended"] = ext.astype(np.uint8) * 255
        st["mask"] = st["extended"]  # the final stage stays last
        best = replace(best, mask=ext, stages=st)
    return best


def _extend_bands(mask: np.ndarray, frac: float, min_span: float = 0.4,
                  max_rms_frac: float = 0.004) -> np.ndarray:
    """Extend each band of ``mask`` beyond its ends along straight edges fitted to it (written
    here: a per-row left/right edge, fitted by a robust straight line in the row index; for a
    band closer to horizontal the same on the transposed mask). Only bands that are long (they
    span at least ``min_span`` of the image along their axis) and straight (edge residual RMS
    at most ``max_rms_frac`` of the image diagonal) are extended, by at most ``frac`` times
    their own length; rows the band already covers are left alone. Curved tracks are therefore
    not extrapolated."""
    out = mask.copy()
    diag = float(np.hypot(*mask.shape))
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    for lab in range(1, n):
        comp = labels == lab
        ys, xs = np.nonzero(comp)
        if len(ys) < 20:
            continue
        evals, evecs = np.linalg.eigh(np.cov(np.vstack([xs, ys])))
        major = evecs[:, 1]
        vertical = abs(major[1]) >= abs(major[0])
        c = comp if vertical else comp.T
        o = out if vertical else out.T  # a view: writing into it writes into out
        H, W = c.shape
        rows = np.nonzero(c.any(axis=1))[0]
        span = rows.max() - rows.min() + 1
        if len(rows) < 10 or span < min_span * H:
            continue
        idx = np.arange(W)
        left = np.where(c[rows], idx, W).min(axis=1).astype(float)
        right = np.where(c[rows], idx, -1).max(axis=1).astype(float)
        fits, rms = [], []
        for edge in (left, right):
            keep = np.ones(len(rows), bool)
            for _ in range(3):  # robust straight line: refit without > 3 MAD residuals
                coef = np.polyfit(rows[keep], edge[keep], 1)
                res = edge - np.polyval(coef, rows)
                mad = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep]))) + 0.5
                keep = np.abs(res) <= 3 * mad
            fits.append(coef)
            rms.append(float(np.sqrt(np.mean(res[keep] ** 2))))
        if max(rms) > max_rms_frac * diag:
            log.info("rut band %d not extended: edge RMS %.1f px (curved or ragged)", lab,
                     max(rms))
            continue
        L = int(round(frac * span))
        new_rows = np.r_[np.arange(max(0, rows.min() - L), rows.min()),
                         np.arange(rows.max() + 1, min(H, rows.max() + 1 + L))]
        if len(new_rows) == 0:
            continue
        xl = np.polyval(fits[0], new_rows)
        xr = np.polyval(fits[1], new_rows)
        for r, a, b in zip(new_rows, xl, xr, strict=True):
            if b <= a or b < 0 or a > W - 1:
                continue
            o[r, max(0, int(np.ceil(a))):min(W, int(np.floor(b)) + 1)] = True
    return out


# ------------------------------------------------------------------ tracks cue (real frames)


def no_surface_mask(gray: np.ndarray, cfg: RutConfig) -> tuple[np.ndarray, np.ndarray]:
    """Where a single real frame shows no measurable ground: sky, black, the image border.

    Written here (no library does this for rover frames). Sky: the smooth region (fine-scale
    texture ``|g - G_1(g)|`` smoothed over 1 % of the diagonal, below ``sky_texture_frac`` times
    its median over the lower half of the frame) connected to the top edge; it lies above the
    horizon, so every pixel above the lowest sky pixel of its column is sky too. Black: pixels
    darker than ``black_frac`` times the median grey level connected to the image border
    (vignetted corners, the black wedges of linearized frames). The sky is grown downward by
    ``horizon_frac`` of the diagonal (the horizon and the far field right below it), the black
    by 1 % of the diagonal, and a border of 1 % of the diagonal is dropped. Rover hardware is
    NOT found here (a solar panel or a mast part passes as ground).

    Args:
        gray: (h, w) uint8 grey image.
        cfg: :class:`RutConfig` (``sky_texture_frac``, ``black_frac``, ``horizon_frac``).

    Returns:
        ground (h, w) bool (True where the ground may be searched) and sky (h, w) bool.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    g = gray.astype(np.float32)
    tex = cv2.GaussianBlur(np.abs(g - cv2.GaussianBlur(g, (0, 0), 1.0)), (0, 0), 0.01 * diag)
    smooth = tex < cfg.sky_texture_frac * max(float(np.median(tex[h // 2:])), 1e-3)
    _, lab = cv2.connectedComponents(smooth.astype(np.uint8), connectivity=4)
    top = np.unique(lab[0][smooth[0]])
    sky = np.isin(lab, top[top > 0])
    lowest = np.where(sky.any(axis=0), h - 1 - np.argmax(sky[::-1], axis=0), -1)
    sky = np.arange(h)[:, None] <= lowest[None, :]
    black = g < cfg.black_frac * float(np.median(g))
    _, lab = cv2.connectedComponents(black.astype(np.uint8), connectivity=4)
    edge = np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    black = np.isin(lab, edge[edge > 0])
    m = max(1, int(round(cfg.horizon_frac * diag)))
    below = np.zeros((2 * m + 1, 3), np.uint8)
    below[: m + 1, :] = 1  # dst(y) = max src(y - k), k = 0..m: the sky grows downward only
    bad = cv2.dilate(sky.astype(np.uint8), below) > 0
    kb = _odd(0.01 * diag)
    bad |= cv2.dilate(black.astype(np.uint8), np.ones((kb, kb), np.uint8)) > 0
    b = max(2, int(round(0.01 * diag)))
    bad[:b], bad[-b:], bad[:, :b], bad[:, -b:] = True, True, True, True
    return ~bad, sky


def _flatten_log(gray: np.ndarray, ground: np.ndarray, cfg: RutConfig) -> np.ndarray:
    """Log grey level with the illumination removed, in robust z units, clipped.

    A polynomial of degree ``track_poly_degree`` in (x, y) fitted to the log grey level of the
    ground (least squares, refitted twice without > 3 MAD residuals) removes vignetting (Navcam
    frames are 30 % darker at the edges) and the sun's gradient; then the normalised Gaussian
    blur of ``flatten_sigma_frac`` of the diagonal (over the ground only) removes albedo patches
    larger than a track. The result is divided by its robust standard deviation (1.4826 MAD)
    and clipped at +-``track_clip``, so that a rock or a shadow weighs no more than soil.
    Pixels off the ground are 0.
    """
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    gm = ground.astype(np.float32)
    lg = np.log(np.maximum(gray.astype(np.float32), 1.0))
    deg = int(cfg.track_poly_degree)
    if deg > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        xn, yn = 2 * xx / w - 1, 2 * yy / h - 1
        terms = [xn**i * yn**j for i in range(deg + 1) for j in range(deg + 1 - i)]
        sub = ground.copy()
        sub[1::2, :] = False  # every other row is plenty for a smooth fit
        sub[:, 1::2] = False
        A = np.stack([t[sub] for t in terms], axis=1).astype(np.float64)
        b = lg[sub].astype(np.float64)
        keep = np.ones(b.size, bool)
        for _ in range(3):
            coef, *_ = np.linalg.lstsq(A[keep], b[keep], rcond=None)
            res = b - A @ coef
            mad = 1.4826 * float(np.median(np.abs(res[keep]))) + 1e-9
            keep = np.abs(res) < 3 * mad
        lg = lg - sum(c * t for c, t in zip(coef, terms, strict=True)).astype(np.float32)
    sb = (cfg.flatten_sigma_frac or 0.08) * diag
    flat = lg - _big_blur(lg * gm, sb) / np.maximum(_big_blur(gm, sb), 1e-3)
    v = flat[ground]
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med))) + 1e-9
    return (np.clip((flat - med) / mad, -cfg.track_clip, cfg.track_clip) * gm).astype(np.float32)


def _straight_edges(gray: np.ndarray, ground: np.ndarray, cfg: RutConfig) -> np.ndarray:
    """(n, 4) float: line segments (x0, y0, x1, y1) at least ``hardware_edge_frac`` of the
    diagonal long whose midpoint lies on the ground: OpenCV's LSD line segment detector
    (``cv2.createLineSegmentDetector``). Soil, rocks and wheel tracks have no straight edges
    that long (measured on the five real frames: none on a track); the rims of solar panels,
    a deck or a mast do."""
    h, w = gray.shape
    if cfg.hardware_edge_frac <= 0:
        return np.zeros((0, 4))
    segs = cv2.createLineSegmentDetector().detect(gray)[0]
    if segs is None:
        return np.zeros((0, 4))
    segs = segs.reshape(-1, 4).astype(np.float64)
    length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    segs = segs[length >= cfg.hardware_edge_frac * np.hypot(h, w)]
    mx = np.clip(np.round((segs[:, 0] + segs[:, 2]) / 2).astype(int), 0, w - 1)
    my = np.clip(np.round((segs[:, 1] + segs[:, 3]) / 2).astype(int), 0, h - 1)
    return segs[ground[my, mx]]


def _edged_by_hardware(band: np.ndarray, W: int, edges: np.ndarray, L: float,
                       cfg: RutConfig) -> bool:
    """A band whose side runs along long straight edges (:func:`_straight_edges`): the parts
    of the edges within the band grown by its width and within ``hardware_edge_deg`` of its
    direction cover at least ``hardware_edge_cover`` of its length."""
    if edges.shape[0] == 0 or L <= 0:
        return False
    ys, xs = np.nonzero(band)
    if xs.size < 10:
        return False
    P = np.c_[xs, ys].astype(np.float64)
    _, evec = np.linalg.eigh(np.cov((P - P.mean(axis=0)).T))
    u = evec[:, -1]
    zone = cv2.dilate(band.astype(np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * W + 1, 2 * W + 1))) > 0
    h, w = band.shape
    cover = 0.0
    for x0, y0, x1, y1 in edges:
        d = np.array([x1 - x0, y1 - y0])
        n = float(np.hypot(*d))
        if abs(float(d @ u)) / n < np.cos(np.deg2rad(cfg.hardware_edge_deg)):
            continue
        t = np.linspace(0.0, 1.0, max(2, int(n)))
        xi = np.clip(np.round(x0 + t * d[0]).astype(int), 0, w - 1)
        yi = np.clip(np.round(y0 + t * d[1]).astype(int), 0, h - 1)
        cover += n * float(zone[yi, xi].mean())
    return cover >= cfg.hardware_edge_cover * L


def _box(a: np.ndarray, kw: int, kh: int) -> np.ndarray:
    return cv2.boxFilter(a, cv2.CV_32F, (kw, kh), normalize=False, borderType=cv2.BORDER_CONSTANT)


def _band_maps(flat: np.ndarray, ground: np.ndarray, cfg: RutConfig) -> list:
    """Bar-contrast maps for the straight-band search (:func:`_best_band`), computed once.

    For each direction (``track_angles`` over 180 degrees, skipping those within
    ``track_min_tilt_deg`` of horizontal: the far field's ridges and the horizon) the image is
    rotated so that the direction is vertical; there, for each width in ``track_widths``
    (fractions of the diagonal), box filters give the mean over a short window
    (``track_window_frac`` of the diagonal long, the width wide) minus the mean of each flank
    (``width / 2`` wide, beside it), over ground pixels only. A bar differs from BOTH flanks
    with the same sign (a step edge, such as the rim of a solar panel, differs from one flank
    only), so the weaker of the two contrasts is kept; at the image or ground edge one flank is
    enough. The contrast is divided by its robust scale (1.4826 MAD) into z. The maps are smooth
    over the window and the width, so they are kept point-sampled every ``win / 4`` rows and
    ``width / 3`` columns.

    Returns:
        a list of (angle_deg, rotation (2, 3), canvas size, width_px, row step, column step,
        z_bright, z_dark, valid) with the sampled (r, c) maps.
    """
    h, w = flat.shape
    diag = float(np.hypot(h, w))
    size = int(np.ceil(np.hypot(h, w))) + 2
    centre = (w / 2.0, h / 2.0)
    win = _odd(cfg.track_window_frac * diag)
    rs = max(1, win // 4)
    out = []
    for ang in np.arange(cfg.track_angles) * (180.0 / cfg.track_angles):
        if abs(ang - 90.0) < cfg.track_min_tilt_deg:
            continue  # a direction rotated by 90 degrees to vertical is horizontal in the image
        M = cv2.getRotationMatrix2D(centre, float(ang), 1.0)
        M[0, 2] += size / 2 - centre[0]
        M[1, 2] += size / 2 - centre[1]
        G = (cv2.warpAffine(ground.astype(np.float32), M, (size, size)) > 0.5).astype(np.float32)
        F = cv2.warpAffine(flat, M, (size, size)) * G
        for wf in cfg.track_widths:
            W = _odd(wf * diag)
            fw = _odd(0.5 * W)
            off = (W + fw) // 2
            cs = max(1, W // 3)
            si, ni = _box(F, W, win)[::rs, ::cs], _box(G, W, win)[::rs, ::cs]
            sf, nf = _box(F, fw, win), _box(G, fw, win)
            sl, nl = np.roll(sf, off, axis=1)[::rs, ::cs], np.roll(nf, off, axis=1)[::rs, ::cs]
            sr, nr = np.roll(sf, -off, axis=1)[::rs, ::cs], np.roll(nf, -off, axis=1)[::rs, ::cs]
            okl, okr = nl >= 0.5 * fw * win, nr >= 0.5 * fw * win
            valid = (ni >= 0.5 * W * win) & (okl | okr)
            if valid.sum() < 50:
                continue
            mi = si / np.maximum(ni, 1)
            dl = np.where(okl, mi - sl / np.maximum(nl, 1), np.nan)
            dr = np.where(okr, mi - sr / np.maximum(nr, 1), np.nan)
            v = np.where(np.isnan(dl), dr, dl)[valid]
            scale = 1.4826 * float(np.median(np.abs(v - np.median(v)))) + 1e-9
            zb = np.where(valid, np.fmin(dl, dr), 0) / scale
            zd = -np.where(valid, np.fmax(dl, dr), 0) / scale
            out.append((float(ang), M, size, W, rs, cs, zb.astype(np.float32),
                        zd.astype(np.float32), valid))
    return out


def _best_band(maps: list, blocked: np.ndarray, shape: tuple[int, int], cfg: RutConfig):
    """The strongest straight band not yet taken: along every column of every map of
    :func:`_band_maps`, the contiguous run maximising the sum of ``z - track_bias`` (Kadane's
    maximum subarray, vectorised with a cumulative sum and its running minimum; pixels off the
    ground or in ``blocked`` count ``-track_bias``). A track is long and consistently brighter
    (or darker) than both sides, a rock is short, noise drifts negative. The score is that sum
    (in pixels along the run) divided by the diagonal. Bands whose lower end is above the near
    field (the bottom ``track_near_frac`` of the frame, where a rover sees its own tracks) are
    skipped. Written here (a Radon-like search; no library finds tracks).

    Returns:
        (score, band mask (h, w) bool, sign (+1 bright / -1 dark), width_px, length_px,
        angle_deg), or None.
    """
    h, w = shape
    diag = float(np.hypot(h, w))
    best = None
    rot_blocked = {}
    for ang, M, size, W, rs, cs, zb, zd, valid in maps:
        if ang not in rot_blocked:
            rot_blocked[ang] = cv2.warpAffine(blocked.astype(np.uint8), M, (size, size),
                                              flags=cv2.INTER_NEAREST) > 0
        ok = valid & ~rot_blocked[ang][::rs, ::cs][: valid.shape[0], : valid.shape[1]]
        Minv = cv2.invertAffineTransform(M)
        for sign, z in ((1, zb), (-1, zd)):
            gain_in = np.where(ok, z - cfg.track_bias, -cfg.track_bias) * rs
            C = np.vstack([np.zeros((1, z.shape[1]), np.float32), np.cumsum(gain_in, axis=0)])
            gain = C - np.minimum.accumulate(C, axis=0)
            order = np.argsort(gain.max(axis=0))[::-1][:8]  # the best columns, near field first
            for x in order:
                j = int(np.argmax(gain[:, x]))
                score = float(gain[j, x]) / diag
                if best is not None and score <= best[0]:
                    break
                i = int(np.argmin(C[: j + 1, x]))
                X = x * cs
                ys = [Minv[1, 0] * X + Minv[1, 1] * yy * rs + Minv[1, 2] for yy in (i, j)]
                if max(ys) < (1 - cfg.track_near_frac) * h:
                    continue
                best = (score, (M, size, W, X, i * rs, j * rs), sign, float(ang))
                break
    if best is None:
        return None
    score, (M, size, W, X, i, j), sign, ang = best
    band = np.zeros((size, size), np.uint8)
    band[i:j, max(0, X - W // 2):X + W // 2 + 1] = 1
    bmask = cv2.warpAffine(band, cv2.invertAffineTransform(M), (w, h),
                           flags=cv2.INTER_NEAREST) > 0
    return score, bmask, sign, W, j - i, ang


def _bar_contrast(flat: np.ndarray, ground: np.ndarray, p: np.ndarray, u: np.ndarray,
                  W: float, L: float) -> float:
    """Mean of ``flat`` in a W x L rectangle centred at p along u, minus the mean of each
    W/2-wide flank beside it; the weaker of the two (bars differ from both flanks); NaN when
    the rectangle leaves the ground."""
    n = np.array([-u[1], u[0]])
    t = np.linspace(-L / 2, L / 2, max(3, int(L)))
    s_in = np.linspace(-W / 2, W / 2, max(3, int(W)))
    s_out = np.linspace(W / 2 + 1, W, max(2, int(W / 2)))

    def mean(ss):
        pts = p[None, None, :] + t[:, None, None] * u + ss[None, :, None] * n
        x, y = pts[..., 0].ravel(), pts[..., 1].ravel()
        h, w = flat.shape
        if x.min() < 0 or y.min() < 0 or x.max() > w - 1 or y.max() > h - 1:
            return np.nan
        g = ndimage.map_coordinates(ground.astype(np.float32), [y, x], order=0)
        if g.mean() < 0.8:
            return np.nan
        return float(ndimage.map_coordinates(flat, [y, x], order=1).mean())

    mi, ml, mr = mean(s_in), mean(-s_out), mean(s_out)
    if np.isnan(mi) or (np.isnan(ml) and np.isnan(mr)):
        return np.nan
    return float(np.nanmin([mi - ml, mi - mr]))


def _follow(flat: np.ndarray, ground: np.ndarray, band: np.ndarray, sign: int, W: int,
            cfg: RutConfig, ranges: np.ndarray | None) -> np.ndarray:
    """Continue a kept band past both its ends along a possibly curving track: step half a
    width at a time, turning by at most ``follow_turn_deg`` toward the direction whose bar
    contrast (:func:`_bar_contrast`, in the band's polarity, window 2 widths) is highest,
    while it stays above ``follow_min_z``. With ``ranges`` (a camera model) the width scales
    with the inverse ground range (a track narrows with distance). Returns the swept mask."""
    h, w = flat.shape
    ys, xs = np.nonzero(band)
    out = np.zeros((h, w), np.uint8)
    if xs.size < 10:
        return out > 0
    P = np.c_[xs, ys].astype(np.float64)
    c = P.mean(axis=0)
    ev, evec = np.linalg.eigh(np.cov((P - c).T))
    u = evec[:, -1]
    proj = (P - c) @ u
    rng_ref = None
    if ranges is not None:
        r = ranges[band]
        r = r[np.isfinite(r)]
        rng_ref = float(np.median(r)) if r.size else None
    turns = np.deg2rad(np.linspace(-cfg.follow_turn_deg, cfg.follow_turn_deg, 5))
    for d0 in (u, -u):
        p = c + d0 * (proj.max() if d0 is u else -proj.min())
        d = d0.copy()
        pts = [p.copy()]
        for _ in range(400):
            Wp = float(W)
            if rng_ref is not None:
                ri, ci = int(np.clip(p[1], 0, h - 1)), int(np.clip(p[0], 0, w - 1))
                rp = float(ranges[ri, ci])
                if not np.isfinite(rp) or rp > cfg.ortho_range_m:
                    break
                Wp = float(np.clip(W * rng_ref / max(rp, 1e-3), 3, 3 * W))
            best = None
            for a in turns:
                ca, sa = np.cos(a), np.sin(a)
                dd = np.array([ca * d[0] - sa * d[1], sa * d[0] + ca * d[1]])
                nn = np.array([-dd[1], dd[0]])
                for k in (-0.25, 0.0, 0.25):
                    q = p + dd * (Wp / 2) + nn * (k * Wp)
                    z = _bar_contrast(flat, ground, q + dd * Wp, dd, Wp, 2 * Wp)
                    if not np.isnan(z) and (best is None or sign * z > best[0]):
                        best = (sign * z, q, dd)
            if best is None or best[0] < cfg.follow_min_z:
                break
            _, p, d = best
            pts.append(p.copy())
            cv2.line(out, tuple(int(round(v)) for v in pts[-2]), tuple(int(round(v)) for v in p),
                     1, max(1, int(round(Wp))))
    return (out > 0) & ground


def _search_bands(flat: np.ndarray, ground: np.ndarray, cfg: RutConfig, rng,
                  ranges: np.ndarray | None = None, view=None,
                  edges: np.ndarray | None = None):
    """The band search and snap of :func:`_tracks_chain` on one (flattened) image: returns
    the mask, the ``bands`` stage, the band rows, their polarities and the total score. With
    ``ranges`` (metres from the camera to each pixel's ground point, inf above the horizon) a
    band whose median range is beyond ``ortho_range_m`` is rejected (far field)."""
    h, w = flat.shape
    avail = ground.copy()
    bands_img = np.zeros((h, w), np.uint8)
    mask = np.zeros((h, w), bool)
    rows, pols, total = [], [], 0.0
    maps = _band_maps(flat, ground, cfg)
    for _ in range(cfg.max_components + cfg.track_max_rejects):
        if len(pols) >= cfg.max_components:
            break
        found = _best_band(maps, ~avail, (h, w), cfg)
        if found is None or found[0] < cfg.track_min_score:
            break
        score, band, sign, W, L, ang = found
        band &= ground
        contrast = float(np.mean(sign * flat[band])) if band.any() else 0.0
        ys, xs = np.nonzero(band)
        # a near-vertical band hugging the left or right border is the vignetting's residue
        hugs = (bool(xs.size) and min(ang, 180.0 - ang) < cfg.track_min_tilt_deg
                and min(xs.mean(), w - 1 - xs.mean()) < max(2 * W, 0.04 * w))
        far = (ranges is not None and bool(band.any())
               and float(np.median(ranges[band])) > cfg.ortho_range_m)
        edged = (edges is not None and bool(band.any()) and not hugs and not far
                 and _edged_by_hardware(band, W, edges, float(L), cfg))
        kept = (bool(band.any()) and contrast <= cfg.track_max_contrast and not hugs and not far
                and not edged)
        rows.append([float(band.sum()), L / max(W, 1), float(L),
                     float(xs.mean()) if xs.size else 0.0, float(ys.mean()) if ys.size else 0.0,
                     1.0 if kept else 0.0])
        verdict = ("kept" if kept else "rejected (border)" if hugs
                   else "rejected (far field: beyond ortho_range_m)" if far
                   else "rejected (along straight edges: rover hardware)" if edged
                   else "rejected (contrast: hardware, shadow or patch)")
        log.info("rut tracks cue: band %s, angle %.0f deg, width %d px, length %d px, score "
                 "%.2f, contrast %.2f -> %s", "bright" if sign > 0 else "dark", ang, W, L,
                 score, contrast, verdict)
        avail &= ~(cv2.dilate(band.astype(np.uint8), np.ones((W, W), np.uint8)) > 0)
        bands_img[band & (bands_img == 0)] = 255 if kept else 96
        if not kept:
            continue
        zone = (cv2.dilate(band.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (W, W))) > 0) & ground
        sm = cv2.GaussianBlur(flat, (0, 0), max(W / 4.0, 1.0))
        s8 = np.clip(sign * sm * (127.0 / cfg.track_clip) + 128, 0, 255).astype(np.uint8)
        tz = pso_otsu_threshold(s8, zone, cfg.pso_iterations, cfg.pso_particles, rng)
        part = (s8 > tz) & zone
        _, lab = cv2.connectedComponents(part.astype(np.uint8), connectivity=8)
        ids = np.unique(lab[band & part])
        part = ndimage.binary_fill_holes(np.isin(lab, ids[ids > 0]) | band)
        mask |= part if part.sum() <= 2 * band.sum() else band
        if cfg.track_follow and view is None:
            mask |= _follow(flat, ground, band, sign, W, cfg, ranges)
        elif cfg.track_follow:  # follow on the ground-plane view, where the width is constant
            ov, fo, go = view
            bo = cv2.remap(band.astype(np.float32), ov.to_image_x, ov.to_image_y,
                           cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0.5
            Wo = _odd(cfg.wheel_width_m / ov.px_m) if cfg.wheel_width_m > 0 else W
            so = _follow(fo, go, bo & go, sign, Wo, cfg, None)
            mask |= cv2.remap(so.astype(np.float32), ov.to_ortho_x, ov.to_ortho_y,
                              cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=0) >= 0.5
            mask &= ground
        pols.append("bright" if sign > 0 else "dark")
        total += score
    return mask, bands_img, rows, pols, total


def _ortho_search(flat: np.ndarray, ground: np.ndarray, cfg: RutConfig, rng, stages: dict):
    """:func:`_search_bands` on the ground-plane view (:mod:`lunarviz.rutfinding.groundview`) of the
    flattened image, the mask mapped back to the image. With ``wheel_width_m`` the band widths
    are that width times ``track_width_factors`` on the ground (a track has one width there)."""
    h, w = flat.shape
    empty = np.zeros((h, w), bool)
    nothing = (empty, np.zeros((h, w), np.uint8), [], [], 0.0)
    try:
        ov = ortho_maps(cfg.camera, (h, w), cfg.ortho_range_m, cfg.ortho_px)
    except InputError as exc:
        log.info("rut tracks cue: no ground-plane view (%s); no track searched", exc)
        return nothing
    G = cv2.remap(ground.astype(np.float32), ov.to_image_x, ov.to_image_y, cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0.5
    G &= ov.valid
    F = cv2.remap(flat, ov.to_image_x, ov.to_image_y, cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=0) * G
    stages["ortho"] = np.clip(F * (127.0 / cfg.track_clip) + 128, 0, 255).astype(np.uint8)
    if G.sum() < 0.05 * G.size or G.sum() < 0.02 * h * w:
        log.info("rut tracks cue: %.1f m^2 of ground within %.1f m; no track searched",
                 G.sum() * ov.px_m**2, cfg.ortho_range_m)
        return nothing
    ocfg = cfg
    if cfg.wheel_width_m > 0:
        d = float(np.hypot(*G.shape))
        ocfg = replace(cfg, track_widths=tuple(
            k * cfg.wheel_width_m / ov.px_m / d for k in cfg.track_width_factors))
    mo, bo, rows, pols, total = _search_bands(F, G, ocfg, rng)
    stages["ortho_bands"] = bo
    back = cv2.remap(mo.astype(np.float32), ov.to_ortho_x, ov.to_ortho_y, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0) >= 0.5
    bands = cv2.remap(bo, ov.to_ortho_x, ov.to_ortho_y, cv2.INTER_NEAREST,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return back & ground, bands, rows, pols, total


def _tracks_chain(gray: np.ndarray, cfg: RutConfig, rng) -> RutMask:
    """The tracks cue, for real single rover frames (sky, horizon, rocks, rover hardware).

    Stages: ``gray``; ``surface`` (255 where ground may be searched, see
    :func:`no_surface_mask`); ``flattened`` (see :func:`_flatten_log`, 128 = ground level);
    ``equalized`` (the paper's histogram equalisation of it, for display and the PSO-Otsu value
    reported); ``bands`` (the straight bands found by :func:`_best_band`, one after the other,
    each removed from the search before the next; kept 255, rejected 96); ``refined`` (each kept
    band snapped to the track's edges: the paper's PSO-Otsu threshold of the flattened image
    smoothed over a quarter of the band's width, in the band's polarity, inside the band grown
    by its own width, the part connected to the band; kept only if it at most doubles the band,
    else the band itself);
    ``components`` (= refined, kept 255); ``mask``.

    A band is rejected (and the search goes on) when its mean contrast is above
    ``track_max_contrast`` robust standard deviations: churned or compacted soil differs from
    the ground by about 0.5-1 (measured on the Spirit and Perseverance tracks); rover hardware,
    deep shadows and bright patches differ by more (1.0-2.1 measured). The search stops when the
    best band scores below ``track_min_score`` or ``max_components`` bands are kept.
    """
    h, w = gray.shape
    stages: dict[str, np.ndarray] = {"gray": gray}
    ground, _ = no_surface_mask(gray, cfg)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(v) for v in cfg.roi)
        inside = np.zeros((h, w), bool)
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        if not inside.any():
            raise InputError(f"rut roi {cfg.roi} is empty for a {w}x{h} image")
        ground &= inside
    stages["surface"] = ground.astype(np.uint8) * 255
    empty = np.zeros((h, w), bool)
    if ground.sum() < 0.05 * h * w:
        log.info("rut tracks cue: only %.1f %% of the frame is ground; no track searched",
                 100 * ground.mean())
        for name in ("flattened", "equalized", "bands", "refined", "components", "mask"):
            stages[name] = np.zeros((h, w), np.uint8)
        return RutMask(empty, 0, "dark", stages, np.zeros((0, 6)), 0.0)
    flat = _flatten_log(gray, ground, cfg)
    stages["flattened"] = np.clip(flat * (127.0 / cfg.track_clip) + 128, 0, 255).astype(np.uint8)
    eq = cv2.equalizeHist(stages["flattened"])
    stages["equalized"] = eq
    t = pso_otsu_threshold(eq, ground, cfg.pso_iterations, cfg.pso_particles, rng)

    if cfg.camera is not None and cfg.ortho_search:
        mask, bands_img, rows, pols, total = _ortho_search(flat, ground, cfg, rng, stages)
    else:
        ranges = None if cfg.camera is None else ground_range(cfg.camera, (h, w))
        view = None
        if cfg.camera is not None and cfg.track_follow:
            try:
                ov = ortho_maps(cfg.camera, (h, w), cfg.ortho_range_m, cfg.ortho_px)
                go = cv2.remap(ground.astype(np.float32), ov.to_image_x, ov.to_image_y,
                               cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=0) > 0.5
                go &= ov.valid
                fo = cv2.remap(flat, ov.to_image_x, ov.to_image_y, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0) * go
                view = (ov, fo, go)
            except InputError:
                view = None
        edges = _straight_edges(gray, ground, cfg)
        mask, bands_img, rows, pols, total = _search_bands(flat, ground, cfg, rng, ranges, view,
                                                           edges=edges)
    stages["bands"] = bands_img
    stages["refined"] = mask.astype(np.uint8) * 255
    stages["components"] = stages["refined"]
    if cfg.track_to_border and mask.any():
        # the border strip was left out of the search (box filters), not out of the ground:
        # a track that reaches it goes on to the frame's edge
        mask = _continue_to_border(mask)
    stages["mask"] = mask.astype(np.uint8) * 255
    polarity = max(set(pols), key=pols.count) if pols else "dark"
    stats = np.array(rows) if rows else np.zeros((0, 6))
    return RutMask(mask, int(t), polarity, stages, stats, total)


def _continue_to_border(mask: np.ndarray, frac: float = 0.01) -> np.ndarray:
    """``mask`` continued across the frame's border strip (``frac`` of the diagonal, >= 2 px):
    the strip's pixels take the value of the nearest pixel inside it (the band search's box
    filters leave the strip out, the ground goes on to the edge)."""
    h, w = mask.shape
    b = max(2, int(round(frac * np.hypot(h, w))))
    if min(h, w) <= 2 * b:
        return mask
    inner = np.ascontiguousarray(mask[b:-b, b:-b].astype(np.uint8))
    return mask | (cv2.copyMakeBorder(inner, b, b, b, b, cv2.BORDER_REPLICATE) > 0)


def _texture_z(gray: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """Fine-scale texture of the ground in robust z units (0 off the ground): the log of the
    local energy of the log grey level's high-pass (``log g - G(log g)``, sigma 0.17 % of the
    diagonal: grain and pebble scale), averaged over 0.5 % of the diagonal, minus its normalised
    blur over 8 % (texture fades with distance up the frame), over the MAD of the ground."""
    h, w = gray.shape
    diag = float(np.hypot(h, w))
    gm = ground.astype(np.float32)
    lg = np.log(np.maximum(gray.astype(np.float32), 1.0))
    hp = lg - cv2.GaussianBlur(lg, (0, 0), 0.0017 * diag)
    sw = 0.005 * diag
    e = cv2.GaussianBlur(hp * hp * gm, (0, 0), sw) / np.maximum(cv2.GaussianBlur(gm, (0, 0), sw),
                                                                1e-3)
    le = np.log(e + 1e-6)
    le = le - _big_blur(le * gm, 0.08 * diag) / np.maximum(_big_blur(gm, 0.08 * diag), 1e-3)
    v = le[ground]
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med))) + 1e-9
    return ((le - med) / mad * gm).astype(np.float32)


def _fill_border_pockets(mask: np.ndarray) -> np.ndarray:
    """Fill the gaps of a mask that open onto the frame's edge over less than the mask's width
    (twice its largest inscribed radius) and are smaller than a quarter of it: a hole of the
    track that the frame cut open (``binary_fill_holes`` fills only closed holes). The rest
    of the ground touches the edge over far more than a track's width and is left alone."""
    if not mask.any():
        return mask
    width = 2.0 * float(cv2.distanceTransform(
        np.pad(mask, 1, constant_values=True).astype(np.uint8), cv2.DIST_L2, 5).max())
    n, lab = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4)
    edge = np.r_[lab[0], lab[-1], lab[1:-1, 0], lab[1:-1, -1]]
    contact = np.bincount(edge, minlength=n)
    area = np.bincount(lab.ravel(), minlength=n)
    fill = (contact > 0) & (contact < width) & (area < 0.25 * mask.sum())
    fill[0] = False  # label 0 is the mask itself
    return mask | fill[lab]


def grow_smooth(gray: np.ndarray, mask: np.ndarray, cfg: RutConfig) -> np.ndarray:
    """Grow a tracks-cue mask into the smooth soil beside it (``RutConfig.track_grow``).

    A wheel presses the ground's pebbles and grains into a smoother surface, and the part of a
    track the band search misses (its other edge, a second track cut by the frame border) is
    often no darker or brighter than the ground, only smoother. Each connected part of
    ``mask`` (a kept band, snapped) is a seed; a ground pixel (:func:`no_surface_mask`) joins
    when it is connected to a seed through pixels whose texture (:func:`_texture_z`) is more
    than ``track_grow_z`` below the ground's, within ``track_grow_dist`` times the seed's width
    (twice its largest inscribed radius) of it. The grown part is opened over 1 % of the
    diagonal (no thin leaks), holes are filled and it is continued into the border strip like
    the band mask. Runs on the frame at up to ``track_grow_px`` pixels (the band search runs
    coarser: the texture is finer than its grid). Written here (no library grows a region on a
    texture statistic seeded like this; GrabCut on brightness and texture was measured worse:
    it drops a track's tread marks, which are textured like the ground).

    Args:
        gray: (H, W) uint8 grey frame.
        mask: (H, W) bool, the tracks cue's mask; an empty mask comes back unchanged.
        cfg: :class:`RutConfig`.

    Returns:
        (H, W) bool: ``mask`` and what grew from it.
    """
    if not mask.any():
        return mask
    H, W = gray.shape
    f = min(1.0, cfg.track_grow_px / max(H, W)) if cfg.track_grow_px else 1.0
    g, m = gray, mask
    if f < 1.0:
        size = (max(8, round(W * f)), max(8, round(H * f)))
        g = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        m = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5
    h, w = g.shape
    diag = float(np.hypot(h, w))
    ground, _ = no_surface_mask(g, cfg)
    if cfg.roi is not None:
        x0, y0, x1, y1 = (int(round(v * f)) for v in cfg.roi)
        inside = np.zeros((h, w), bool)
        inside[max(0, min(y0, y1)):max(y0, y1), max(0, min(x0, x1)):max(x0, x1)] = True
        ground &= inside
    if not (m & ground).any():
        return mask
    smooth = ground & (_texture_z(g, ground) < -cfg.track_grow_z)
    zone = np.zeros((h, w), bool)
    n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    for i in range(1, n):
        part = lab == i
        width = 2.0 * float(cv2.distanceTransform(part.astype(np.uint8), cv2.DIST_L2, 5).max())
        dist = cv2.distanceTransform((~part).astype(np.uint8), cv2.DIST_L2, 5)
        zone |= dist <= cfg.track_grow_dist * width
    cand = (smooth & zone) | (m & ground)
    _, lab = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
    ids = np.unique(lab[m & ground])
    grown = np.isin(lab, ids[ids > 0])
    k = _odd(0.01 * diag)
    grown = cv2.morphologyEx(grown.astype(np.uint8), cv2.MORPH_OPEN,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    grown = ndimage.binary_fill_holes((grown & ground) | m)
    grown = _continue_to_border(grown)
    grown = _fill_border_pockets(grown)
    if f < 1.0:
        grown = cv2.resize(grown.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR) >= 0.5
    log.info("rut tracks cue: grown into smooth soil: %.2f %% -> %.2f %% of the frame",
             100 * mask.mean(), 100 * (grown | mask).mean())
    return grown | mask


def extract_rut(
    image: np.ndarray,
    config: RutConfig = RutConfig(),
    rng: np.random.Generator | int | None = 0,
) -> RutMask:
    """Extract the rut mask from one image (the paper's Fig. 4 chain, or the walls or tracks cue).

    Args:
        image: (H, W) grey or (H, W, 3) BGR image, uint8/uint16/float.
        config: :class:`RutConfig`.
        rng: seed or generator for the PSO.

    Returns:
        :class:`RutMask`. With ``polarity="auto"`` the chain runs for both polarities with the
        same seed and the one with the higher component score (sum of area x elongation of the
        kept components) wins. The mask may be empty (no elongated component found); the caller
        decides whether that is an error.
    """
    if config.cue not in CUES:
        raise InputError(f"rut cue {config.cue!r}: expected one of {', '.join(CUES)}")
    if config.polarity not in POLARITIES:
        raise InputError(
            f"rut polarity {config.polarity!r}: expected one of {', '.join(POLARITIES)}")
    gray = to_gray_u8(image)
    if min(gray.shape) < 8:
        raise InputError(
            f"image of {gray.shape[1]}x{gray.shape[0]} px is too small for rut extraction")
    seed = np.random.default_rng(rng).integers(0, 2**63 - 1)
    full = gray
    H, W = gray.shape
    f = 1.0
    work = config.track_work_px if config.cue == "tracks" else config.work_px
    if work and max(H, W) > work:
        f = work / max(H, W)
        gray = cv2.resize(gray, (max(8, round(W * f)), max(8, round(H * f))),
                          interpolation=cv2.INTER_AREA)
        if config.roi is not None:
            config = replace(config, roi=tuple(int(round(v * f)) for v in config.roi))
        if config.camera is not None:
            config = replace(config, camera=config.camera.scaled(f))
    if config.cue == "walls":
        best = _walls_chain(gray, config, seed)
    elif config.cue == "tracks":
        best = _tracks_chain(gray, config, seed)
    elif config.polarity != "auto":
        best = _chain(gray, config.polarity, config, seed)
    else:
        results = [_chain(gray, p, config, seed) for p in ("dark", "bright")]
        best = max(results, key=lambda r: r.score)
        log.info("rut polarity auto: dark score %.0f, bright score %.0f -> %s",
                 results[0].score, results[1].score, best.polarity)
    if f != 1.0:
        up = cv2.resize(best.mask.astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
        best = replace(best, mask=up >= 0.5)
    if config.cue == "tracks" and config.track_grow and best.mask.any():
        cfg_full = replace(config, roi=None if config.roi is None else
                           tuple(v / f for v in config.roi))
        grown = grow_smooth(full, best.mask, cfg_full)
        stages = {k: v for k, v in best.stages.items() if k != "mask"}
        size = best.stages["mask"].shape[::-1]
        stages["grown"] = (cv2.resize((grown & ~best.mask).astype(np.uint8), size,
                                      interpolation=cv2.INTER_AREA) > 0).astype(np.uint8) * 255
        stages["mask"] = (cv2.resize(grown.astype(np.float32), size,
                                     interpolation=cv2.INTER_AREA) >= 0.5).astype(np.uint8) * 255
        best = replace(best, mask=grown, stages=stages)
    return best
