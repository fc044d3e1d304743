"""The marker tracker core: adaptive Kalman tracking of every marker in every view (paper 3.2).

One :class:`MarkerTracker` follows all markers of a session through the frames of one camera:
``update(image, stamp_ns) -> Markers2D``. Per frame, for all tracks at once (numpy, no Python
loop over markers; with ``tracker.kernel`` compiled, the search is :mod:`.search_kernel`, the
rest of the step :mod:`.step_kernel` and the report of steps 7 and 8 :mod:`.confirm_kernel`,
the same arithmetic: docs/tracking.md):

1. predict each track with the batched constant-velocity filter (:mod:`.kalman`, step 2);
2. search a window around the prediction whose half-size is ``gate_sigmas`` times the predicted
   position sigma, clipped to [``min_search_px``, ``search_window_px``] (beyond the paper: a
   gate sized from the covariance), for the minimum of the RGB correlation cost (eq. 3,
   :mod:`.templates`, step 3);
3. where that fails (cost above ``lost_cost`` or the minimum on the gate's rim: the marker
   accelerated more than the filter expected), search again around the prediction moved by the
   mean innovation of the marker's measured neighbours (the local motion of the face);
4. refine the best integer match to sub-pixel (:mod:`.subpixel`);
5. reject matches whose cost exceeds ``lost_cost``, that fall outside the view's polygon,
   that claim a dot another track of the view already holds, or that lie past the midpoint
   toward a same-coloured twin close in the layout (``twin_px``: :func:`twin_pairs`); update
   the filter with the others, sigma_p^2 = sigma_base^2 + alpha * Cost (step 4);
6. a rejected marker is PREDICTED: it follows the mean displacement of its ``neighbours``
   nearest measured neighbours in that view; after ``predicted_frames`` frames it is LOST; it
   keeps being searched (with a window capped at ``reacquire_px``) and is re-acquired when a
   good match reappears near that prediction;
7. a re-acquired track is *tentative* (reported PREDICTED, its measurements still update the
   filter) until it was measured ``confirm_frames`` frames in a row (the M-of-N confirmation of
   track management) with its offsets to its layout neighbours within ``confirm_layout_px`` of
   theirs when last confirmed (:mod:`.confirm`): a re-acquisition of the wrong dot seldom holds
   that long, or sits off the layout. A track re-acquired while a twin is not measured (it may
   hold the twin's dot, 8 px from its own: the layout cannot tell) stays tentative until a
   checked pair of step 8 puts it on its epipolar line or the twin is measured again. The
   tracks snapped at initialisation and those a user placed are confirmed at once;
8. a marker measured in the front view and a mirror must lie on its epipolar line (the
   mirror's normal u fitted on the first frame's tracks, paper eqs. 6-11) within
   ``epipolar_px``; otherwise one view is blamed (the mirror where the front view agrees with
   the other mirror; else a track not confirmed before a confirmed one; else the shorter run
   of measurements; both on a tie), reported PREDICTED and confirmed again once a checked
   pair clears its doubt or it was LOST (:mod:`.epipolar`). Report only, as step 7. A marker
   measured in the other view of such a pair is matched more loosely (``paired_lost_cost``,
   ``paired_reacquire_cost`` in steps 2-6): the check catches a wrong match there.
9. a track still not reported measured whose marker is reported measured in the other view of
   a checked pair is sought on that measurement's epipolar line, within ``line_search_px`` of
   the foot of its prediction (:mod:`.line_search`): the dot found there (``line_min_coverage``
   px of the nominal colour, within ``epipolar_px`` of the line, inside the view's polygon,
   clear of the view's measured dots) is reported MEASURED, with no eq. 3 cost.
   It finds the dots seen past ~60 deg whose eq. 3 cost against the frame-0 template is too
   high for step 5. Report only: the track's filter and state are not changed.

Interlace (``interlace``): 0 progressive input; 1 interlaced frames tracked as frames, each
measurement is taken at the mean instant of its two fields (a quarter frame after the frame's
stamp) and moved back by a quarter frame of the track's velocity; 2 the even and odd fields are
tracked as two line-doubled images half a frame apart (twice the rate; the output is the state
at the even field, the frame's stamp).
"""
from __future__ import annotations

import numpy as np

from facecap_common.errors import FacecapError
from facecap_common.session import VIEWS, Session, TrackerConfig
from facecap_common.stages import Markers2D, MarkerStatus
from facecap_geometry.mirrors_file import load_mirrors

from .dots import detect_dots
from .initialise import register_layout
from . import confirm_kernel, line_kernel, search_kernel, step_kernel
from .confirm import TrackConfirmation
from .epipolar import EpipolarCheck
from .kalman import BatchedKalman
from .line_search import CENTROID_STEPS, RETRY_MAX_FRAMES, search_along_lines
from .search_kernel import NO_FIELD
from .subpixel import (colour_match, dot_and_background, intensity_centroid, locate_dot,
                       quadratic_vertex)
from .templates import PackedImage, Templates, extract

#: Half-sizes the search windows are rounded up to, so the windows of all tracks are searched
#: in a few batches of equal size.
WINDOW_BUCKETS_PX = (2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30)
#: A minimum this close (px) to the gate's rim may be the edge of a deeper minimum outside.
RIM_MARGIN_PX = 1.0
#: Initial velocity uncertainty of a new or re-acquired track (px/frame): the face may already
#: be moving.
INITIAL_VELOCITY_SIGMA_PX = 2.0
#: Fraction of a frame by which the mean instant of two interlaced fields follows the even one.
FIELD_MEAN_DELAY_FRAMES = 0.25
INTERLACE_MODES = (0, 1, 2)
#: Sub-pixel refinements (docs/tracking.md compares them): the vertex of the cost surface plus
#: the dot's offset in the template, or the contrast centroid around the best integer match.
SUBPIXEL_METHODS = ("quadratic", "centroid")
#: A window-size bucket of fewer tracks is searched with the next larger windows: a batch costs
#: ~60 NumPy calls whatever its size.
MIN_BATCH_TRACKS = 8
#: Radius (px) around the best candidate inside which other candidates are the same dot.
UNIQUE_RADIUS_PX = 2.5
#: A track that lost its dot to another looks again without the nearest this many held dots.
EXCLUDED_DOTS = 8
#: A dot held by another track excludes candidates within this many min_separation_px.
EXCLUSION_SCALE = 2.0
#: Mean chromaticity shift toward the marker's colour over the 3x3 around a snapped dot's
#: centre: about 4 x the noise of a 3x3 mean of chromaticity (3 DN on a grey of ~220 summed DN
#: gives ~0.004). A dim mirror image of a green dot on the dark ruler shifts it by ~0.02, the
#: printed colours by ~0.5, so the threshold is absolute, not a fraction of the nominal colour.
SNAP_MIN_CHROMA = 0.015
#: A dot whose 3x3 mean chromaticity shift reaches this fraction of the printed colour's is found
#: whatever its shape (the 1 px-covered 3x3 of a normal dot).
SNAP_MIN_FRACTION = 1.0 / 9.0
#: A fainter dot is found only where its chromaticity blob is round: minor / major second moment
#: in the 5x5 around it (a facing dot ~0.8; edge-on slivers past 70 deg ~0.3-0.45).
SNAP_MIN_ROUNDNESS = 0.6
#: Floor of a dot's initial colour match (a dot seen edge-on is mostly skin).
MIN_DOTNESS = 0.2
#: A mirror without enough front/mirror pairs for its normal at the start is fitted again on
#: the confirmed tracks every this many frames (step 8).
EPIPOLAR_REFIT_FRAMES = 10
#: The retry's matches when no track is retried (positions, costs, flags, best pixels).
_NO_MATCHES = (np.empty((0, 2)), np.empty(0), np.empty(0, bool), np.empty((0, 2), np.int64))


class TrackerError(FacecapError):
    """The tracker cannot run with this session, configuration or image."""


class MarkerTracker:
    """Adaptive Kalman tracker of all markers in all views (paper section 3.2).

    ``update(image_bgr (H, W, 3) uint8, stamp_ns) -> Markers2D`` with arrays (V, N) in
    :data:`VIEWS` order. The first call initialises from ``session.initial_positions()``,
    snapping each click to the dot centre in that frame (``tracker.initialise: seeds``), or
    registers that layout to the dots of the first frame seen (``register``, :mod:`.initialise`:
    a start mid-take); ``auto`` registers unless ``at_reference`` (the first frame given is the
    one the session's positions were set on).
    """

    def __init__(self, session: Session, config: TrackerConfig | None = None, *,
                 subpixel: str = "centroid", at_reference: bool = True):
        if subpixel not in SUBPIXEL_METHODS:
            raise TrackerError(f"subpixel: expected one of {', '.join(SUBPIXEL_METHODS)}, "
                               f"got {subpixel!r}")
        self.subpixel = subpixel
        self.at_reference = bool(at_reference)
        self.session = session
        self.config = cfg = config if config is not None else session.tracker
        if int(cfg.interlace) not in INTERLACE_MODES:
            raise TrackerError(f"tracker.interlace: expected 0 (progressive), 1 (interlaced, "
                               f"per frame) or 2 (per field), got {cfg.interlace!r}")
        for key in ("initialise", "kernel"):
            if getattr(cfg, key) not in TrackerConfig.CHOICES[key]:
                raise TrackerError(f"tracker.{key}: expected one of "
                                   f"{', '.join(TrackerConfig.CHOICES[key])}, got "
                                   f"{getattr(cfg, key)!r}")
        if cfg.kernel == "compiled" and not search_kernel.available():
            raise TrackerError("tracker.kernel: compiled needs numba (pip install numba, or "
                               "make venv); set kernel: numpy or auto")
        #: the compiled search (:mod:`.search_kernel`) implements the centroid refinement only
        self.compiled = (cfg.kernel != "numpy" and search_kernel.available()
                         and subpixel == "centroid")
        if self.compiled:     # load it from numba's cache now, not on the first frame (~0.3 s)
            search_kernel.compile_now()
        #: the rest of a step compiled too (:mod:`.step_kernel`, :mod:`.confirm_kernel`; False:
        #: NumPy around the compiled search, the reference the tests compare it with)
        self.compiled_step = self.compiled
        self.n_views, self.n_markers = len(VIEWS), len(session.markers)
        n = self.n_views * self.n_markers
        self._n = n
        self._view = np.repeat(np.arange(self.n_views), self.n_markers)      # (T,) per track
        self._marker = np.tile(np.arange(self.n_markers), self.n_views)
        self._initial = session.initial_positions().reshape(n, 2)
        bgr = session.marker_colours()[:, ::-1].astype(np.float32)
        self._nominal = np.tile(bgr, (self.n_views, 1))                       # (T, 3) BGR
        self._twins, self._twin_axis, self._twin_sep = twin_pairs(
            self._initial, self._view, self._nominal, cfg.twin_px, cfg.min_separation_px)
        self._polygons = [session.views.get(v) for v in VIEWS]
        self._edges, self._has_polygon = polygon_edges(self._polygons)
        self._active = np.zeros(n, bool)          # has a template (placed at least once)
        self._status = np.full(n, MarkerStatus.LOST, np.uint8)
        self._missed = np.zeros(n, np.int64)      # consecutive rejected frames
        # step 7 (.confirm): its layout neighbours are fixed by the first output
        #: (N,) each marker's motion group (:func:`motion_groups`): the neighbours whose
        #: motion a predicted track follows, and whose layout a re-acquisition must keep, are
        #: of its own group
        self._motion_group = motion_groups(session)
        self._confirmation = TrackConfirmation(cfg.confirm_frames, cfg.confirm_layout_px,
                                               cfg.neighbours, self._motion_group)
        # step 8 (.epipolar): the mirror normals of a previous run's mirrors.yaml, else fitted
        # on the first output (and later, on confirmed tracks, where too few pairs were seen)
        self.epipolar = EpipolarCheck(session.camera, cfg.epipolar_px, self.n_views,
                                      [v for v in range(1, self.n_views)
                                       if self._has_polygon[v]])
        if session.reconstruction.mirrors_file and cfg.epipolar_px > 0:
            try:
                self.epipolar.use_mirrors(load_mirrors(
                    session.resolve(session.reconstruction.mirrors_file)))
            except FacecapError as e:
                raise TrackerError(f"tracker: {e}") from None
        self._runs = np.zeros(n, np.int64)        # consecutive measured frames (step 8's blame)
        self._doubted = np.zeros(n, bool)         # blamed by step 8 and not cleared since
        self._last = np.full((n, 2), np.nan)      # position after the previous step
        self._cost = np.full(n, np.nan)
        self._offset = np.zeros((n, 2))           # dot centre minus template centre (px)
        self._dot = np.zeros((n, 3), np.float32)  # the dot's seen colour (BGR) ...
        self._bg = np.zeros((n, 3), np.float32)   # ... and the skin's around it
        self._dotness = np.ones(n)                # colour_match of the dot at initialisation
        self._faint = np.zeros(n, bool)           # a full dot seen faintly (dim mirror)
        self._neighbours = np.zeros((n, 0), np.int64)
        self._pending: dict[int, np.ndarray] = {}
        self._gate = np.full(n, np.nan)           # search window half-size of the last step
        self.templates = Templates(n, int(cfg.template_px))
        self.kf = BatchedKalman(n, cfg.velocity_sigma_px, dt=self._dt)
        self.frame = 0
        #: tracks the line search (step 9) reported measured in the last update
        self.line_measured = 0
        #: tracks the search measured in the last update but reported PREDICTED (steps 7, 8,
        #: and not found by step 9): doubted by the epipolar check, and the others (a
        #: re-acquisition not confirmed yet, or a loose match whose pair could not be checked)
        self.withheld_epipolar = 0
        self.withheld_unconfirmed = 0
        self._tentative = np.zeros((self.n_views, self.n_markers), bool)   # step 7's, (V, N)
        self._tentative_flat = np.zeros(n, bool)   # ... as the compiled report writes it
        #: re-acquired beside a twin that is not measured, and not verified since (step 7)
        self._unverified = np.zeros(n, bool)
        self._no_limits = np.empty(0)              # the compiled report's "no strict limits"
        self._lens_D = line_kernel.lens_coefficients(session.camera)   # (5,) plumb_bob
        self._line_misses = np.zeros(n, np.int64)   # step 9: searches in a row that missed
        self._line_retry = np.zeros(n, np.int64)    # ... and the frame of the next one

    # ---- public API ----------------------------------------------------------------------
    @property
    def _dt(self) -> float:
        return 0.5 if int(self.config.interlace) == 2 else 1.0

    @property
    def _fields(self) -> tuple:
        return (0, 1) if int(self.config.interlace) == 2 else (None,)

    def update(self, image: np.ndarray, stamp_ns: int) -> Markers2D:
        """Track one frame (H, W, 3) uint8 BGR; returns the markers of this frame."""
        self._check_image(image)
        image = PackedImage(image)          # once per frame: every patch gather reads it
        if self.frame == 0:
            self._initialise(image)
            out = self._confirm(self._result(0, stamp_ns, self._measured_now),
                                np.ones(self._n, bool))
        else:
            placed = np.zeros(self._n, bool)
            placed[list(self._pending)] = True      # a user's placement needs no confirmation
            self._apply_pending(image)
            limits = self._cost_limits()      # the step's, and the report's strict ones
            out = self._confirm(self._result(self.frame, stamp_ns,
                                             self._step(image, self._fields[0], limits)),
                                placed, limits[2])
            out = self._search_lines(image, out)
            if self.line_measured:            # step 9 reported some of them measured
                self._count_withheld(out.status == MarkerStatus.MEASURED)
        if int(self.config.interlace) == 2:   # the odd field, half a frame later
            self._step(image, 1)
        self.frame += 1
        return out

    def _out_of_order(self, act, z, pred, accept) -> np.ndarray:
        """(k,) the accepted matches of tracks ``act`` past the midpoint toward a twin's
        accepted match, else its prediction, along the twins' axis in the session's layout
        (:func:`twin_pairs`); NumPy of :func:`.step_kernel.out_of_order` (the same
        arithmetic), which runs where the search is compiled."""
        if self.compiled:
            return step_kernel.out_of_order(act, z, pred, accept, self._twins, self._twin_axis,
                                            self._twin_sep, self._n)
        local = np.full(self._n, -1)
        local[act] = np.arange(len(act))
        twins = self._twins[act]                                             # (k, K)
        j = np.where(twins >= 0, local[np.maximum(twins, 0)], -1)
        estimate = np.where(accept[:, None], z, pred)[np.maximum(j, 0)]       # (k, K, 2)
        axis, sep = self._twin_axis[act], self._twin_sep[act]
        with np.errstate(invalid="ignore"):
            along = (z[:, None, 0] - estimate[..., 0]) * axis[..., 0] + \
                (z[:, None, 1] - estimate[..., 1]) * axis[..., 1]
            past = (j >= 0) & (along > -0.5 * sep)
        return accept & past.any(axis=1)

    def _confirm(self, m: Markers2D, trusted: np.ndarray,
                 strict: np.ndarray | None = None) -> Markers2D:
        """Steps 7 and 8 (:mod:`.confirm`, :mod:`.epipolar`): the measured tracks of ``m`` not
        confirmed (``trusted`` (T,) bool: snapped or placed this frame, confirmed at once) or
        doubted (blamed for a pair off its epipolar line, and not cleared since) reported
        PREDICTED, with no cost or sigma, as a
        predicted track is; so is a match accepted only under a ``paired_`` cost (above
        ``strict`` (T,)) whose pair could not be checked this frame. Only the report changes:
        the filter has taken their measurements."""
        measured = m.status == MarkerStatus.MEASURED
        trusted = trusted.reshape(measured.shape)
        # step 8: a track blamed for a pair off its epipolar line counts as not measured (the
        # user's clicks and placements are exempt, and then count as the longest measured).
        # The blame goes to a track not confirmed last frame before a confirmed one (both on a
        # tie), then to the shorter run of measurements
        runs = self._runs.reshape(measured.shape)
        if self._confirmation.confirmed is not None:
            runs = np.where(self._confirmation.confirmed.reshape(measured.shape), runs + 1, 0)
        blamed = self._inconsistent(m.uv, measured, runs)
        if self.compiled_step and self._confirmation.started:
            tentative, out = self._report_compiled(m, trusted, blamed, strict)
        else:
            tentative = self._report(m, measured, trusted, blamed & ~trusted, strict)
            out = m if not tentative.any() else Markers2D(
                m.frame, m.stamp_ns, m.uv,
                np.where(tentative, np.uint8(MarkerStatus.PREDICTED), m.status),
                np.where(tentative, np.nan, m.cost), np.where(tentative, np.nan, m.sigma_px))
        if self.epipolar.unfitted and self.frame % EPIPOLAR_REFIT_FRAMES == 0 and self.frame:
            self.epipolar.fit(m.uv, measured & ~tentative, self.epipolar.unfitted)
        return out

    def _report(self, m: Markers2D, measured, trusted, blamed, strict) -> np.ndarray:
        """(V, N) the tentative tracks of :meth:`_confirm` after the blame ``blamed`` (V, N);
        the doubt, the runs, step 7's confirmation and the withheld counts updated (NumPy: the
        reference of :func:`.confirm_kernel.report`)."""
        checked = self.epipolar.checked(measured)
        # a blamed track stays doubted (withheld) until a checked pair is on its line again,
        # it is LOST (a later re-acquisition is a new claim) or a user places it
        doubted = ~trusted & (m.status != MarkerStatus.LOST) & (
            blamed | (self._doubted.reshape(measured.shape) & ~checked))
        self._doubted = doubted.reshape(-1)
        consistent = measured & ~doubted
        self._runs = np.where(measured.reshape(-1), self._runs + 1, 0)
        if trusted.any() and self.frame:
            self._runs[trusted.reshape(-1)] = self._runs.max() + 1
        if strict is not None:
            with np.errstate(invalid="ignore"):
                loose = measured & (m.cost > strict.reshape(measured.shape))
            consistent &= ~(loose & ~checked)
        tentative = measured & ~self._confirmation.update(m.uv, consistent, trusted)
        if self._twins.shape[1] and self._confirmation.frames > 1:
            # a track re-acquired while a twin is not measured may hold the twin's dot: it is
            # unverified until a checked pair puts it on its line or the twin is measured
            # again (the order of twins then applies); not with the confirmation off
            flat, placed = measured.reshape(-1), trusted.reshape(-1)
            twin_missing = ((self._twins >= 0) & ~flat[np.maximum(self._twins, 0)]).any(axis=1)
            verified = (checked & ~doubted).reshape(-1)
            self._unverified = (self._unverified | (flat & (self._runs == 1) & twin_missing)) \
                & flat & twin_missing & ~verified & ~placed
            tentative |= self._unverified.reshape(measured.shape)
        self._tentative = tentative
        self._count_withheld(~tentative)
        return tentative

    def _report_compiled(self, m: Markers2D, trusted, blamed, strict) -> tuple:
        """:meth:`_report` and the report's Markers2D in one compiled loop
        (:func:`.confirm_kernel.report`, bit-identical): (V, N) the tentative tracks, and
        ``m`` with them PREDICTED."""
        c = self._confirmation
        status, cost, sigma = (np.empty_like(m.status), np.empty_like(m.cost),
                               np.empty_like(m.sigma_px))
        n_tentative, doubted = confirm_kernel.report(
            np.ascontiguousarray(m.uv.reshape(-1, 2)), m.status.reshape(-1), m.cost.reshape(-1),
            m.sigma_px.reshape(-1), trusted.reshape(-1), blamed.reshape(-1),
            self._no_limits if strict is None else strict.reshape(-1), self.epipolar.normal_rows,
            self.frame == 0, c.frames, c.layout_px, c._nb, c._same, c._offset, c._run,
            c.confirmed, self._runs, self._doubted, self._twins, self._unverified,
            self._tentative_flat, status.reshape(-1), cost.reshape(-1), sigma.reshape(-1))
        self.withheld_epipolar = doubted
        self.withheld_unconfirmed = n_tentative - doubted
        self._tentative = self._tentative_flat.reshape(status.shape)
        if not n_tentative:
            return self._tentative, m
        return self._tentative, Markers2D(m.frame, m.stamp_ns, m.uv, status, cost, sigma)

    def _count_withheld(self, reported: np.ndarray) -> None:
        """``withheld_epipolar`` and ``withheld_unconfirmed``: step 7's tentative tracks not
        ``reported`` (V, N) bool measured, by whether step 8 doubts them."""
        held = self._tentative & ~reported
        self.withheld_epipolar = int((held & self._doubted.reshape(held.shape)).sum())
        self.withheld_unconfirmed = int(held.sum()) - self.withheld_epipolar

    def _inconsistent(self, uv: np.ndarray, measured: np.ndarray,
                      runs: np.ndarray) -> np.ndarray:
        """Step 8's blame, :meth:`.epipolar.EpipolarCheck.inconsistent` (the NumPy reference),
        compiled where the search is (:func:`.line_kernel.inconsistent`: ~0.1 ms a frame less
        for 55 x 3 tracks)."""
        ep = self.epipolar
        if not self.compiled or not ep.active:
            return ep.inconsistent(uv, measured, runs)
        out = np.empty(measured.shape, bool)
        line_kernel.inconsistent(np.ascontiguousarray(uv, float), measured,
                                 np.ascontiguousarray(runs, np.int64), ep.normal_rows,
                                 self.session.camera.K, self._lens_D, ep.max_px / ep.focal, out)
        return out

    def _search_lines(self, image, m: Markers2D) -> Markers2D:
        """Step 9 (:mod:`.line_search`): the tracks of ``m`` not reported measured whose marker
        is reported measured in the other view of a checked epipolar pair, sought near their
        prediction on that measurement's epipolar line. A dot found there inside the view's
        polygon and clear of the dots the view's measured tracks hold is reported MEASURED at
        its centroid, with no eq. 3 cost and the sigma of the loosest match a search
        accepts (``paired_lost_cost``). Report only: the tracks' filters, templates and states
        are not changed. ``line_measured`` counts them."""
        cfg = self.config
        self.line_measured = 0
        if cfg.line_search_px <= 0 or not self.epipolar.active:
            return m
        measured = m.status == MarkerStatus.MEASURED
        delay = FIELD_MEAN_DELAY_FRAMES if int(cfg.interlace) == 1 else 0.0
        sigma = float(np.sqrt(cfg.sigma_base_px ** 2 + cfg.alpha * cfg.paired_lost_cost))
        shape = measured.shape
        uv, status = m.uv.reshape(-1, 2).copy(), m.status.reshape(-1).copy()
        cost, sig = m.cost.reshape(-1).copy(), m.sigma_px.reshape(-1).copy()
        if self.compiled:
            self.line_measured = line_kernel.search_tracks(
                image.bgr, NO_FIELD if self._fields[0] is None else self._fields[0],
                np.ascontiguousarray(m.uv), measured, self.epipolar.normal_rows, self._active,
                self._last, self._nominal, self.kf.s, delay, self.session.camera.K,
                self._lens_D, max(int(round(cfg.line_search_px)), 1), int(cfg.centroid_px),
                CENTROID_STEPS, float(cfg.line_min_coverage), float(cfg.epipolar_px),
                EXCLUSION_SCALE * cfg.min_separation_px, self._edges, self._has_polygon, sigma,
                self.frame, RETRY_MAX_FRAMES, self._line_misses, self._line_retry, uv, status,
                cost, sig)
        else:
            t, found_uv = self._search_lines_numpy(image, m, measured, delay)
            uv[t], status[t], cost[t], sig[t] = found_uv, MarkerStatus.MEASURED, np.nan, sigma
            self.line_measured = len(t)
        if not self.line_measured:
            return m
        return Markers2D(m.frame, m.stamp_ns, uv.reshape(shape + (2,)), status.reshape(shape),
                         cost.reshape(shape), sig.reshape(shape))

    def _search_lines_numpy(self, image, m: Markers2D, measured: np.ndarray,
                            delay: float) -> tuple:
        """Step 9 in NumPy (the reference of :func:`.line_kernel.search_tracks`): the flat
        indices (k,) of the tracks found and their positions (k, 2); the misses in a row and
        the retry frames updated as the kernel does."""
        cfg = self.config
        flat = measured.reshape(-1)
        self._line_misses[flat], self._line_retry[flat] = 0, 0
        view, normal = self.epipolar.partners(measured)
        view, normal = view.reshape(-1), normal.reshape(-1, 3)
        t = np.flatnonzero((view >= 0) & ~flat & self._active & np.isfinite(self._last[:, 0])
                           & (self.frame >= self._line_retry))
        partners = m.uv.reshape(-1, 2)[view[t] * self.n_markers + self._marker[t]]
        uv, found = search_along_lines(image, self.session.camera, partners, normal[t],
                                       self._last[t], self._nominal[t], cfg.line_search_px,
                                       cfg.line_min_coverage, cfg.epipolar_px,
                                       int(cfg.centroid_px), self._fields[0])
        uv = uv - delay * self.kf.s[t, :, 1]
        held = np.where(measured[..., None], m.uv, np.nan)[self._view[t]]      # (k, N, 2)
        with np.errstate(invalid="ignore"):
            near = np.linalg.norm(held - uv[:, None], axis=-1) <= (
                EXCLUSION_SCALE * cfg.min_separation_px)
        keep = found & self._inside_views(t, uv) & ~near.any(axis=1)
        missed = t[~keep]
        self._line_misses[missed] += 1
        self._line_retry[missed] = self.frame + np.minimum(
            2 ** np.minimum(self._line_misses[missed] - 1, 30), RETRY_MAX_FRAMES)
        self._line_misses[t[keep]], self._line_retry[t[keep]] = 0, 0
        return t[keep], uv[keep]

    @property
    def search_window_px(self) -> np.ndarray:
        """(V, N) half-size (px) of each marker's last search window (the covariance gate);
        NaN where the marker is not tracked in that view."""
        return self._gate.reshape(self.n_views, self.n_markers).copy()

    def reinitialise(self, marker_index: int, view_index: int, uv) -> None:
        """A user correction: restart the track of marker ``marker_index`` in view
        ``view_index`` at ``uv`` (x, y) pixels from the next update (snapped to the dot there,
        template re-taken); NaN ``uv`` marks it occluded: LOST and not searched until placed
        again."""
        if not 0 <= marker_index < self.n_markers or not 0 <= view_index < self.n_views:
            raise TrackerError(f"reinitialise: no marker {marker_index} in view {view_index} "
                               f"(session has {self.n_markers} markers, {self.n_views} views)")
        self._pending[view_index * self.n_markers + marker_index] = np.asarray(uv, float)

    # ---- initialisation ------------------------------------------------------------------
    def _check_image(self, image) -> None:
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 \
                or image.dtype != np.uint8:
            got = getattr(image, "shape", type(image).__name__)
            raise TrackerError(f"tracker: expected an (H, W, 3) uint8 BGR image, got {got}")
        cam = self.session.camera
        if (image.shape[1], image.shape[0]) != (cam.width, cam.height):
            raise TrackerError(f"tracker: image is {image.shape[1]}x{image.shape[0]} but the "
                               f"session's camera is {cam.width}x{cam.height}")

    @property
    def registers(self) -> bool:
        """True when the first frame is initialised by registration (:mod:`.initialise`)."""
        mode = self.config.initialise
        return mode == "register" or (mode == "auto" and not self.at_reference)

    def _initialise(self, image) -> None:
        if not self.registers:
            idx = np.flatnonzero(np.isfinite(self._initial[:, 0]))
            self._start(image, idx, self._initial[idx], self._fields[0])
        else:
            self._register(image)
        # step 8's mirror normals, from the tracks as started
        shape = (self.n_views, self.n_markers)
        uv = self.kf.position.reshape(shape + (2,))
        self.epipolar.fit(uv, (self._status == MarkerStatus.MEASURED).reshape(shape),
                          self.epipolar.unfitted)
        if self.registers:        # a registered pair off its epipolar line is a guess: LOST
            bad = self.epipolar.inconsistent(uv, (self._status == MarkerStatus.MEASURED)
                                             .reshape(shape), np.zeros(shape, np.int64))
            bad = np.flatnonzero(bad.reshape(-1))
            self._status[bad] = MarkerStatus.LOST
            self._missed[bad] = int(self.config.predicted_frames) + 1
        self._measured_now = self._status == MarkerStatus.MEASURED

    def _register(self, image) -> None:
        """Start every seeded track at its marker's place in this frame (beyond the paper,
        :func:`.initialise.register_layout`); a marker whose dot is not found there starts
        LOST (searched, re-acquired near its neighbours' motion)."""
        field = self._fields[0]
        reg = register_layout(detect_dots(image.bgr, self.session), self.session,
                              image=image.bgr)
        uv = reg.uv.reshape(self._n, 2)
        idx = np.flatnonzero(np.isfinite(uv[:, 0]))
        self._start(image, idx, uv[idx], field)
        lost = idx[self._status[idx] != MarkerStatus.MEASURED]
        self._status[lost] = MarkerStatus.LOST
        self._missed[lost] = int(self.config.predicted_frames) + 1

    def _start(self, image, idx: np.ndarray, uv: np.ndarray, field) -> None:
        """(Re)start tracks ``idx`` at the dots nearest to ``uv`` (k, 2)."""
        cfg = self.config
        pos, found, faint = snap(image, uv, self._nominal[idx], int(cfg.snap_px),
                                 int(cfg.centroid_px), field, with_faint=True)
        self._faint[idx] = faint
        centre = np.rint(pos).astype(np.int64)
        self.templates.set(idx, extract(image, centre, int(cfg.template_px), field))
        self._offset[idx] = pos - centre
        dot, bg = dot_and_background(extract(image, centre, int(cfg.template_px) + 1, field),
                                     self._nominal[idx])
        self._dot[idx], self._bg[idx] = dot, bg
        f = colour_match(extract(image, centre, 1, field), dot, bg)
        # no dot found: only a fully dot-coloured match may re-acquire it
        self._dotness[idx] = np.where(found, np.maximum(f[:, 0, 0], MIN_DOTNESS), 1.0)
        self.kf.initialise(idx, pos, cfg.sigma_base_px, INITIAL_VELOCITY_SIGMA_PX)
        self._active[idx] = True
        # a click with no dot under it (hidden, edge-on) starts predicted, not measured
        self._status[idx] = np.where(found, MarkerStatus.MEASURED, MarkerStatus.PREDICTED)
        self._missed[idx] = np.where(found, 0, 1)
        self._last[idx] = pos
        self._cost[idx] = 0.0
        self._neighbours = self._neighbour_lists()

    def _neighbour_lists(self) -> np.ndarray:
        """(T, K) the K nearest active tracks of the same view and motion group (at their
        current positions: :func:`motion_groups`); a track's own index pads short lists."""
        k = int(self.config.neighbours)
        out = np.tile(np.arange(self._n)[:, None], (1, k))
        group = np.tile(self._motion_group, self.n_views)
        for v in range(self.n_views):
            idx = np.flatnonzero(self._active & (self._view == v))
            if len(idx) < 2 or k == 0:
                continue
            p = self._last[idx]
            d = np.linalg.norm(p[:, None] - p[None], axis=2)
            d[group[idx][:, None] != group[idx][None]] = np.inf
            np.fill_diagonal(d, np.inf)
            kk = min(k, len(idx) - 1)
            near = np.argsort(d, axis=1)[:, :kk]
            out[idx, :kk] = np.where(np.isfinite(np.take_along_axis(d, near, axis=1)),
                                     idx[near], idx[:, None])
        return out

    def _apply_pending(self, image) -> None:
        if not self._pending:
            return
        idx = np.array(sorted(self._pending))
        uv = np.array([self._pending[i] for i in idx]).reshape(-1, 2)
        self._pending.clear()
        ok = np.isfinite(uv).all(axis=1)
        if ok.any():
            self._start(image, idx[ok], uv[ok], self._fields[0])
        gone = idx[~ok]              # the user says hidden: not searched until placed again
        self._active[gone] = False
        self._status[gone] = MarkerStatus.LOST

    # ---- one image (a frame, or one field of it) -----------------------------------------
    def _step(self, image, field, limits=None) -> np.ndarray:
        """Predict, search, refine, gate and update every active track on one image;
        returns (T,) bool measured. ``limits``: :meth:`_cost_limits`, if already taken."""
        limits = self._cost_limits() if limits is None else limits
        if self.compiled_step:
            return self._step_compiled(image, field, limits)
        cfg = self.config
        kf = self.kf
        act = np.flatnonzero(self._active)
        kf.predict()
        pred = kf.position[act]
        was_measured = self._status[act] == MarkerStatus.MEASURED
        sigma = kf.innovation_sigma(cfg.sigma_base_px ** 2)[act].max(axis=1)
        gate = np.clip(cfg.gate_sigmas * sigma, cfg.min_search_px, cfg.search_window_px)
        gate = np.where(was_measured, gate, np.minimum(gate, cfg.reacquire_px))
        inside = self._inside_views(act, pred)
        self._gate[:] = np.nan
        self._gate[act] = gate

        # a faint round dot (a dim mirror image of a full dot: the ruler's green on its dark
        # body costs ~0.5 at its true place) is judged beyond what the image noise explains:
        # threshold t becomes c0 + (1 - c0) t; faint slivers (edge-on) are not relaxed
        c0 = np.where(self._faint[act], self.templates.noise_cost(act), 0.0)
        lost_all, reacquire_all = limits[:2]
        lost_cost = c0 + (1.0 - c0) * lost_all[act]

        # pass 1: around the prediction
        z, cost, rim, best = self._search(image, act, pred, gate, field)
        ok = inside & (cost <= lost_cost) & ~rim
        # pass 2: around the prediction moved by the measured neighbours' mean innovation
        retry = inside & ~ok & was_measured
        if retry.any():
            shift, has = self._neighbour_mean(act, z - pred, ok)
            sel = np.flatnonzero(retry & has)
            if len(sel):
                z2, c2, r2, b2 = self._search(image, act[sel], pred[sel] + shift[sel],
                                              gate[sel], field)
                better = sel[c2 < cost[sel]]
                keep = c2 < cost[sel]
                z[better], cost[better], rim[better], best[better] = \
                    z2[keep], c2[keep], r2[keep], b2[keep]
        limit = np.where(was_measured, lost_cost, c0 + (1.0 - c0) * reacquire_all[act])
        accept = inside & (cost <= limit) & ~rim & self._inside_views(act, z)
        # pass 3: a track whose dot a neighbour holds with priority looks again without it
        free = self._exclusive(act, z, cost, accept, was_measured, pred, gate)
        lose = np.flatnonzero(accept & ~free)
        if len(lose):
            held = np.where(accept[:, None], z, np.nan)
            d = self._same_view_distances(act, held)[lose]                      # (l, k)
            near = np.argsort(d, axis=1)[:, :EXCLUDED_DOTS]
            nbz = np.where(np.isfinite(np.take_along_axis(d, near, 1))[..., None],
                           held[near], np.nan)                                  # (l, E, 2)
            z3, c3, _, b3 = self._search(image, act[lose], pred[lose], gate[lose], field,
                                         exclude=nbz)
            z[lose], cost[lose], best[lose] = z3, c3, b3
            accept[lose] = (c3 <= limit[lose]) & self._inside_views(act[lose], z3)
        accept &= self._exclusive(act, z, cost, accept, was_measured, pred, gate)
        # local consistency: a marker moves (nearly) as its measured neighbours do
        disp = z - self._last[act]
        med, has = self._neighbour_mean(act, disp, accept)
        accept &= ~has | (np.linalg.norm(disp - med, axis=1) <= cfg.max_deviation_px)
        # re-acquisition: a dot nearer to another track of the view (its measurement, else its
        # prediction) than to this track's own prediction is that track's, not this one's
        back = np.flatnonzero(accept & ~was_measured)
        if len(back) and self.compiled:
            accept[back[search_kernel.taken_elsewhere(self._view[act], z, pred, accept,
                                                      back)]] = False
        elif len(back):
            owner = np.where(accept[:, None], z, pred)
            both = np.concatenate([z[back], owner])
            d = self._same_view_distances(np.concatenate([act[back], act]), both)
            d = d[:len(back), len(back):]                                    # (b, k)
            d[np.arange(len(back)), back] = np.inf                           # not itself
            own = np.linalg.norm(z[back] - pred[back], axis=1)
            accept[back[d.min(axis=1) < own]] = False
        # the order of twins (``twin_px``): no match past the midpoint toward a close
        # same-coloured marker (lip_surface_06 and lip_contour_06, 8 px apart: one took the
        # other's dot while that one was occluded, in two views at once, which the epipolar
        # check cannot see)
        if self._twins.shape[1]:
            accept &= ~self._out_of_order(act, z, pred, accept)

        if int(cfg.interlace) == 1:       # the measurement is a quarter frame late
            z = z - FIELD_MEAN_DELAY_FRAMES * kf.velocity[act]

        # the filter: measured tracks updated, re-acquired ones restarted at the measurement
        t_meas = act[accept & was_measured]
        t_back = act[accept & ~was_measured]
        var = np.zeros(self._n)
        var[act] = cfg.sigma_base_px ** 2 + cfg.alpha * np.where(np.isfinite(cost), cost, 0)
        zz = np.zeros((self._n, 2))
        zz[act] = np.where(np.isfinite(z), z, 0.0)
        mask = np.zeros(self._n, bool)
        mask[t_meas] = True
        kf.update(zz, var, mask)
        # rejected and lost tracks follow their measured neighbours
        rejected = act[~accept]
        post = kf.position[act]
        disp, has = self._neighbour_mean(act, post - self._last[act], accept)
        vel, _ = self._neighbour_mean(act, kf.velocity[act], accept)
        follow = ~accept & has
        ridx = act[follow]
        if len(ridx):
            kf.s[ridx, :, 0] = self._last[ridx] + disp[follow]
            kf.s[ridx, :, 1] = vel[follow]
        if len(t_back):
            kf.initialise(t_back, zz[t_back], cfg.sigma_base_px, INITIAL_VELOCITY_SIGMA_PX,
                          velocity=vel[accept & ~was_measured])
        self._missed[act[accept]] = 0
        self._missed[rejected] += 1
        self._status[act[accept]] = MarkerStatus.MEASURED
        self._status[rejected] = np.where(self._missed[rejected] > cfg.predicted_frames,
                                          MarkerStatus.LOST, MarkerStatus.PREDICTED)
        self._cost[act] = np.where(accept, cost, np.nan)
        self._last[act] = kf.position[act]

        good = accept & (cost <= c0 + (1.0 - c0) * cfg.adapt_cost)
        if good.any() and cfg.template_rate > 0:
            # cut where the template matched best (measured: better than centring on the
            # measured dot, docs/tracking.md); the position comes from the dot itself
            self.templates.adapt(act[good], extract(image, best[good], int(cfg.template_px),
                                                    field),
                                 cfg.template_rate, cfg.template_anchor)
        measured = np.zeros(self._n, bool)
        measured[act[accept]] = True
        return measured

    def _step_compiled(self, image, field, limits) -> np.ndarray:
        """:meth:`_step` with its stretches between the searches compiled
        (:mod:`.step_kernel`: the same arithmetic in the same order, so the same results bit
        for bit); the searches are :func:`.search_kernel.search` calls as in :meth:`_step`."""
        cfg = self.config
        kf = self.kf
        act = np.flatnonzero(self._active)
        views = self._view[act]
        q = kf._q
        lost_all, reacquire_all = limits[:2]
        pred, was_measured, gate, inside, c0, lost_cost = step_kernel.gate(
            act, kf.s, kf.cov, kf.dt, q[0], q[1], q[2], self._status, self._faint,
            self.templates._noise_cost, self._view, self._edges, self._has_polygon,
            self._gate, float(cfg.sigma_base_px ** 2), float(cfg.gate_sigmas),
            float(cfg.min_search_px), float(cfg.search_window_px), float(cfg.reacquire_px),
            lost_all)
        # pass 1: around the prediction
        z, cost, rim, best = self._search(image, act, pred, gate, field)
        # pass 2: around the prediction moved by the measured neighbours' mean innovation
        ok, sel, centres = step_kernel.retry_centres(act, z, pred, cost, rim, inside,
                                                     was_measured, lost_cost,
                                                     self._neighbours, self._n)
        if len(sel):
            z2, c2, r2, b2 = self._search(image, act[sel], centres, gate[sel], field)
        else:
            z2, c2, r2, b2 = _NO_MATCHES
        accept, limit, lose = step_kernel.accept(
            views, z, cost, rim, best, sel, z2, c2, r2, b2, inside, was_measured, pred, gate,
            c0, lost_cost, reacquire_all[act], self._edges, self._has_polygon,
            float(cfg.min_separation_px))
        # pass 3: a track whose dot a neighbour holds with priority looks again without it
        if len(lose):
            nbz = step_kernel.held_dots(views, z, accept, lose, EXCLUDED_DOTS)  # (l, E, 2)
            z3, c3, _, b3 = self._search(image, act[lose], pred[lose], gate[lose], field,
                                         exclude=nbz)
            z[lose], cost[lose], best[lose] = z3, c3, b3
            accept[lose] = (c3 <= limit[lose]) & self._inside_views(act[lose], z3)
        good, measured = step_kernel.finish(
            act, views, z, cost, accept, was_measured, pred, gate, c0, kf.s, kf.cov,
            self._last, self._status, self._missed, self._cost, self._neighbours,
            FIELD_MEAN_DELAY_FRAMES if int(cfg.interlace) == 1 else 0.0,
            float(cfg.sigma_base_px ** 2), float(cfg.alpha), float(cfg.min_separation_px),
            float(cfg.max_deviation_px), int(cfg.predicted_frames), float(cfg.adapt_cost),
            float(INITIAL_VELOCITY_SIGMA_PX ** 2), self._twins, self._twin_axis,
            self._twin_sep)
        if cfg.template_rate > 0 and good.any():
            self.templates.adapt_compiled(image.bgr, search_kernel.NO_FIELD if field is None
                                          else int(field), act[good], best[good],
                                          cfg.template_rate, cfg.template_anchor)
        return measured

    def _cost_limits(self) -> tuple:
        """(T,) each track's ``lost_cost`` and ``reacquire_cost`` for the next step: the
        ``paired_`` ones for a track whose marker was measured in the other view of an epipolar
        pair (front and a checked mirror) in the last step, where step 8 catches a wrong match;
        and (T,) its strict limit, without the ``paired_`` costs (the report's, step 8). Compiled
        where the step is (:func:`.step_kernel.cost_limits`, the same values)."""
        cfg = self.config
        if self.compiled_step:
            return step_kernel.cost_limits(
                self._status, self._faint, self.templates._noise_cost,
                self.epipolar.normal_rows, float(cfg.lost_cost), float(cfg.reacquire_cost),
                float(cfg.paired_lost_cost), float(cfg.paired_reacquire_cost))
        measured = (self._status == MarkerStatus.MEASURED).reshape(self.n_views,
                                                                   self.n_markers)
        paired = self.epipolar.partnered(measured).reshape(-1)
        c0 = np.where(self._faint, self.templates.noise_cost(slice(None)), 0.0)
        strict = c0 + (1.0 - c0) * np.where(self._status == MarkerStatus.MEASURED,
                                            cfg.lost_cost, cfg.reacquire_cost)
        return (np.where(paired, float(cfg.paired_lost_cost), float(cfg.lost_cost)),
                np.where(paired, float(cfg.paired_reacquire_cost), float(cfg.reacquire_cost)),
                strict)

    def _by_track(self, act, values) -> np.ndarray:
        """(T, ...) array holding ``values`` (k, ...) at tracks ``act``, NaN elsewhere."""
        out = np.full((self._n,) + values.shape[1:], np.nan)
        out[act] = values
        return out

    def _search(self, image, idx, centres, gate, field, exclude=None) -> tuple:
        """Best match near ``centres`` (k, 2) within ``gate`` (k,) px for tracks ``idx``:
        sub-pixel positions (k, 2), eq. 3 cost (k,), and (k,) True where the minimum lies on
        the gate's rim."""
        if self.compiled:
            return self._search_compiled(image, idx, centres, gate, field, exclude)
        cfg = self.config
        k = len(idx)
        z = np.full((k, 2), np.nan)
        cost = np.full(k, np.inf)
        rim = np.zeros(k, bool)
        finite = np.isfinite(centres).all(axis=1)
        ci = np.zeros((k, 2), np.int64)
        ci[finite] = np.rint(centres[finite]).astype(np.int64)
        need = np.ceil(gate)
        radius = np.asarray(WINDOW_BUCKETS_PX)[
            np.minimum(np.searchsorted(WINDOW_BUCKETS_PX, need), len(WINDOW_BUCKETS_PX) - 1)]
        best = np.zeros((k, 2), np.int64)
        quad = np.zeros((k, 2))
        margin = np.full(k, np.inf)
        out = (best, quad, margin, cost, rim)
        # a bucket of a few tracks joins the next larger one: a larger window only adds
        # candidates outside the gate, which do not exist (same outcome, fewer batches)
        sizes = np.unique(radius[finite])
        for small, larger in zip(sizes[:-1], sizes[1:]):
            group = finite & (radius == small)
            if group.sum() < MIN_BATCH_TRACKS:
                radius[group] = larger
        for r in np.unique(radius[finite]):
            self._search_bucket(image, idx, centres, gate, field, exclude, ci,
                                np.flatnonzero(finite & (radius == r)), r, out)
        ok = np.isfinite(cost)
        if ok.any():
            z[ok] = best[ok] + quad[ok] + self._offset[idx[ok]]
            if self.subpixel == "centroid":
                pos, _ = intensity_centroid(image, best[ok], int(cfg.centroid_px), field)
                z[ok] = np.where(np.isfinite(pos), pos, z[ok])
        return z, cost, rim | (margin < cfg.ambiguity_margin), best

    def _search_compiled(self, image, idx, centres, gate, field, exclude) -> tuple:
        """:meth:`_search` by the compiled kernel (:func:`.search_kernel.search`, one loop over
        the tracks; the same procedure, float64 sums)."""
        cfg = self.config
        tpl = self.templates
        # the tracks' rows of the per-track arrays, copied in one compiled call
        dot, bg, dotness, zero_mean, norm, weight = step_kernel.track_terms(
            idx, self._dot, self._bg, self._dotness, tpl._zero_mean, tpl._norm, tpl._weight)
        if exclude is None:
            exclude = np.empty((len(idx), 0, 2))
        best, sub, cost, margin, rim = search_kernel.search(
            image.bgr, search_kernel.NO_FIELD if field is None else int(field),
            np.ascontiguousarray(centres, float), np.ascontiguousarray(gate, float),
            dot, bg, dotness, zero_mean, norm, weight,
            np.ascontiguousarray(exclude, float), int(cfg.template_px),
            float(cfg.colour_weight), float(cfg.distance_weight), int(cfg.search_candidates),
            float(cfg.min_separation_px * EXCLUSION_SCALE), float(cfg.search_window_px),
            RIM_MARGIN_PX, UNIQUE_RADIUS_PX, int(cfg.centroid_px))
        z, flag = step_kernel.search_result(idx, best, sub, cost, margin, rim, self._offset,
                                            float(cfg.ambiguity_margin))
        return z, cost, flag, best

    def _search_bucket(self, image, idx, centres, gate, field, exclude, ci, sel, r,
                       out) -> None:
        """One batch of :meth:`_search`: tracks ``sel`` (m,) (indices into ``idx``) whose
        windows have half-size ``r``; writes their rows of ``out`` = (best, quad, margin, cost,
        rim)."""
        cfg = self.config
        th = int(cfg.template_px)
        best, quad, margin, cost, rim = out
        t = idx[sel]
        m = len(sel)
        rows = np.arange(m)[:, None]
        region = extract(image, ci[sel], r + th, field)                 # (m, R, R, 3)
        c = 2 * r + 1
        off = np.arange(-r, r + 1)
        # cheap terms over the whole window: the colour prior (is the dot's colour here?)
        # and the motion prior (same-colour dots look alike: the nearer is more likely)
        inner = region[:, th - 1:th + c + 1, th - 1:th + c + 1]
        prior = cfg.colour_weight * (1.0 - np.clip(
            colour_match(inner, self._dot[t], self._bg[t])
            / self._dotness[t, None, None], 0.0, 1.0))                    # (m, C, C)
        dx = ci[sel, 0, None] + off - centres[sel, 0, None]              # (m, C)
        dy = ci[sel, 1, None] + off - centres[sel, 1, None]
        d2 = dy[:, :, None] ** 2 + dx[:, None, :] ** 2                     # (m, C, C)
        g2 = gate[sel, None, None] ** 2
        pre = np.where(d2 <= g2, prior + cfg.distance_weight * d2 / g2, np.inf)
        if exclude is not None:       # (m, E, 2) dots held by other tracks
            ex = exclude[sel] - ci[sel, None, :]
            near = ((off[None, None, :, None] - ex[:, :, None, None, 1]) ** 2
                    + (off[None, None, None, :] - ex[:, :, None, None, 0]) ** 2
                    < (cfg.min_separation_px * EXCLUSION_SCALE) ** 2)     # (m, E, C, C)
            pre = np.where(near.any(axis=1), np.inf, pre)
        # eq. 3 at every candidate of the window, or (search_candidates > 0) only at the
        # best by the cheap terms and the 3x3 around the prediction
        flat_pre = pre.reshape(m, -1)
        n_best = int(cfg.search_candidates)
        if 0 < n_best < c * c - 9:
            cand = np.argpartition(flat_pre, n_best - 1, axis=1)[:, :n_best]
            mid = np.clip(r + np.array([-1, 0, 1]), 0, c - 1)
            centre3 = (mid[:, None] * c + mid[None, :]).ravel()
            cand = np.concatenate([cand, np.broadcast_to(centre3, (m, 9))], axis=1)
        else:                                 # exhaustive: every candidate of the window
            cand = np.broadcast_to(np.arange(c * c), (m, c * c))
        ci_, cj_ = np.divmod(cand, c)
        # eq. 3 is offset-invariant: a region of small values keeps its float32 sums exact
        centred = region - region[:, r + th, r + th, None, None]
        eq3 = self.templates.cost_of(t, self.templates.candidates(centred, ci_, cj_))
        total = flat_pre[rows, cand] + eq3
        b = total.argmin(axis=1)
        bi, bj = ci_[np.arange(m), b], cj_[np.arange(m), b]
        s1 = total[np.arange(m), b]
        # distinctiveness: the best candidate beyond a dot radius from the best
        far = (ci_ - bi[:, None]) ** 2 + (cj_ - bj[:, None]) ** 2 > UNIQUE_RADIUS_PX ** 2
        with np.errstate(invalid="ignore"):     # no candidate at all: inf - inf, cost inf
            margin[sel] = np.where(far, total, np.inf).min(axis=1) - s1
        cost[sel] = np.where(np.isfinite(s1), eq3[np.arange(m), b]
                             + prior[np.arange(m), bi, bj], np.inf)
        best[sel] = ci[sel] + np.stack([off[bj], off[bi]], axis=1)
        if self.subpixel == "quadratic":      # eq. 3 on the 3x3 around the best
            ni = np.clip(bi[:, None, None] + np.array([-1, 0, 1])[None, :, None], 0, c - 1)
            nj = np.clip(bj[:, None, None] + np.array([-1, 0, 1])[None, None, :], 0, c - 1)
            ni, nj = np.broadcast_arrays(ni, nj)
            ni, nj = ni.reshape(m, 9), nj.reshape(m, 9)
            s3 = self.templates.cost_of(t, self.templates.candidates(centred, ni, nj)) \
                + prior[rows, ni, nj]
            inner3 = (bi > 0) & (bi < c - 1) & (bj > 0) & (bj < c - 1)
            quad[sel] = np.where(inner3[:, None], quadratic_vertex(
                s3.reshape(m, 3, 3), np.ones((m, 2), np.int64)), 0.0)
        dmin = np.sqrt(d2[np.arange(m), bi, bj])
        rim[sel] = (dmin > gate[sel] - RIM_MARGIN_PX) & (gate[sel] < cfg.search_window_px)

    # ---- helpers on tracks ---------------------------------------------------------------
    def _neighbour_mean(self, act, values, valid) -> tuple:
        """Mean of ``values`` (k, 2) over each track's neighbours that are ``valid`` (k,);
        (k, 2) means and (k,) True where at least one neighbour was valid."""
        if self.compiled:
            return search_kernel.neighbour_mean(act, np.ascontiguousarray(values, float),
                                                np.ascontiguousarray(valid, bool),
                                                self._neighbours, self._n)
        full_v = np.zeros((self._n, 2))
        full_ok = np.zeros(self._n, bool)
        full_v[act] = np.where(np.isfinite(values), values, 0.0)
        full_ok[act] = valid & np.isfinite(values).all(axis=1)
        nb = self._neighbours[act]                                           # (k, K)
        w = full_ok[nb] & (nb != act[:, None])
        cnt = w.sum(axis=1)
        mean = (full_v[nb] * w[..., None]).sum(axis=1) / np.maximum(cnt, 1)[:, None]
        return mean, cnt > 0

    def _exclusive(self, act, z, cost, accept, was_measured, pred, gate) -> np.ndarray:
        """(k,) False for a track whose match lies within ``min_separation_px`` of a
        neighbour's accepted match that has priority: measured before, then the dot nearer to
        its own prediction (in gate units; identity follows motion, same-colour dots look
        alike), then the lower cost."""
        if self.compiled:
            return search_kernel.exclusive(self._view[act], z, cost, accept, was_measured,
                                           pred, gate, float(self.config.min_separation_px))
        full_z = np.full((self._n, 2), np.nan)
        full_z[act] = z
        prio = np.full(self._n, np.inf)
        near = np.sum((z - pred) ** 2, axis=1) / gate ** 2
        prio[act] = np.where(accept, near + cost + np.where(was_measured, 0.0, 10.0), np.inf)
        d = self._same_view_distances(act, z)                           # (k, k)
        clash = (d < self.config.min_separation_px) & (prio[act][None, :] < prio[act][:, None])
        return ~clash.any(axis=1)

    def _same_view_distances(self, act, z) -> np.ndarray:
        """(k, k) distances between the points ``z`` (k, 2) of tracks ``act`` in the same
        view; inf across views, on the diagonal and for NaN points. Computed per view block
        (<= 3 blocks: a third of the pairs)."""
        k = len(act)
        d = np.full((k, k), np.inf)
        v = self._view[act]
        order = np.argsort(v, kind="stable")
        bounds = np.searchsorted(v[order], np.arange(self.n_views + 1))
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b - a < 2:
                continue
            s = order[a:b]
            x, y = z[s, 0], z[s, 1]
            block = np.sqrt((x[:, None] - x[None]) ** 2 + (y[:, None] - y[None]) ** 2)
            block[np.isnan(block)] = np.inf
            np.fill_diagonal(block, np.inf)
            if s[-1] - s[0] == b - a - 1 and (np.diff(s) == 1).all():   # act sorted by view
                d[s[0]:s[-1] + 1, s[0]:s[-1] + 1] = block
            else:
                d[np.ix_(s, s)] = block
        return d

    def _inside_views(self, act, points) -> np.ndarray:
        """(k,) True where ``points`` (k, 2) lie inside their track's view polygon (all views
        at once: :func:`polygon_edges`)."""
        v = self._view[act]
        if self.compiled:
            return search_kernel.inside_views(np.ascontiguousarray(points, float), v,
                                              self._edges, self._has_polygon)
        return _inside_edges(points, self._edges[v]) & self._has_polygon[v]

    def _result(self, frame, stamp_ns, measured) -> Markers2D:
        cfg = self.config
        shape = (self.n_views, self.n_markers)
        if self.compiled_step:
            uv, status, cost, sigma = step_kernel.result(
                self._active, self._status, self.kf.s, measured, self._cost,
                float(cfg.sigma_base_px ** 2), float(cfg.alpha))
            return Markers2D(frame, int(stamp_ns), uv.reshape(shape + (2,)),
                             status.reshape(shape), cost.reshape(shape), sigma.reshape(shape))
        tracked = self._active & (self._status != MarkerStatus.LOST)
        uv = np.where(tracked[:, None], self.kf.position, np.nan)
        meas = measured & (self._status == MarkerStatus.MEASURED)
        cost = np.where(meas, self._cost, np.nan)
        sigma = np.sqrt(cfg.sigma_base_px ** 2 + cfg.alpha * cost)
        status = np.where(self._active, self._status, MarkerStatus.LOST).astype(np.uint8)
        return Markers2D(frame, int(stamp_ns), uv.reshape(shape + (2,)), status.reshape(shape),
                         cost.reshape(shape), sigma.reshape(shape))


# ---- free functions ----------------------------------------------------------------------
def motion_groups(session: Session) -> np.ndarray:
    """(N,) 1 for the markers of the session's rulers (fixed to the world: they do not move
    with the head), 0 for the others (the face and the rigid head set move with the head)."""
    ruler = {name for r in session.rulers for name in r.markers}
    return np.array([1 if m.name in ruler or m.region == "ruler" else 0
                     for m in session.markers], np.int64)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(M,) True where ``points`` (M, 2) lie inside ``polygon`` (K, 2) (even-odd rule, NaN
    points outside), vectorised over points and edges."""
    edges, _ = polygon_edges([polygon])
    return _inside_edges(points, np.broadcast_to(edges[0], (len(points),) + edges.shape[1:]))


def twin_pairs(initial: np.ndarray, view: np.ndarray, colour: np.ndarray, twin_px: float,
               min_px: float):
    """Each track's twins (``tracker.twin_px``): the tracks of its view whose marker has its
    colour and lies within ``twin_px`` of it, and further than ``min_px`` (one dot per track
    already keeps those apart), in the session's layout ``initial`` (T, 2) (the clicks; NaN
    where a view has none). Returns ``twins`` (T, K) indices, -1 padded; ``axis`` (T, K, 2)
    the unit vector toward each; ``sep`` (T, K) the distance to each (px). K = 0 when off."""
    n = len(initial)
    if twin_px <= 0 or n == 0:
        return np.full((n, 0), -1, np.int64), np.zeros((n, 0, 2)), np.zeros((n, 0))
    offset = initial[None, :, :] - initial[:, None, :]                    # (T, T, 2) i -> j
    with np.errstate(invalid="ignore"):
        d = np.sqrt((offset ** 2).sum(axis=2))
        ok = (view[:, None] == view[None]) & (colour[:, None] == colour[None]).all(axis=2) \
            & (d < twin_px) & (d > min_px)
    k = int(ok.sum(axis=1).max())
    twins = np.full((n, k), -1, np.int64)
    axis, sep = np.zeros((n, k, 2)), np.zeros((n, k))
    for i in np.flatnonzero(ok.any(axis=1)):          # once, at start
        js = np.flatnonzero(ok[i])
        twins[i, :len(js)] = js
        sep[i, :len(js)] = d[i, js]
        axis[i, :len(js)] = offset[i, js] / d[i, js, None]
    return twins, axis, sep


def polygon_edges(polygons) -> tuple:
    """The edges (P, K, 4) x0, y0, x1, y1 of ``polygons`` (P of (K_p, 2), or None), padded to
    the longest with edges of zero height (never crossed), and (P,) True where a polygon is
    given."""
    k = max([len(p) for p in polygons if p is not None], default=1)
    out = np.zeros((len(polygons), k, 4))
    for i, p in enumerate(polygons):
        if p is None:
            continue
        p = np.asarray(p, float)
        out[i, :, :2] = out[i, :, 2:] = p[-1]            # padding: zero-height edges
        out[i, :len(p), :2] = p
        out[i, :len(p), 2:] = np.roll(p, -1, axis=0)
    return out, np.array([p is not None for p in polygons])


def _inside_edges(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(M,) even-odd rule of ``points`` (M, 2) against each point's own edges (M, K, 4)."""
    x, y = points[:, 0, None], points[:, 1, None]
    x0, y0, x1, y1 = edges[..., 0], edges[..., 1], edges[..., 2], edges[..., 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        crosses = ((y0 > y) != (y1 > y)) & (x < (x1 - x0) * (y - y0) / (y1 - y0) + x0)
    return (crosses.sum(axis=1) % 2 == 1) & np.isfinite(points).all(axis=1)


def _roundness(f: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(M,) minor / major second moment of the positive weights ``f`` (M, S, S) in the 5x5
    centred at rows ``i``, columns ``j`` (M,) (1: a round blob, ~0: a line)."""
    o = np.arange(-2, 3)
    w = f[np.arange(len(f))[:, None, None], (i[:, None] + o)[:, :, None],
          (j[:, None] + o)[:, None, :]]
    w = np.maximum(w - 0.1 * w.max(axis=(1, 2), keepdims=True), 0.0)
    tot = np.maximum(w.sum(axis=(1, 2)), 1e-9)
    x, y = o[None, None, :], o[None, :, None]
    mx, my = (w * x).sum((1, 2)) / tot, (w * y).sum((1, 2)) / tot
    sxx = (w * x * x).sum((1, 2)) / tot - mx ** 2
    syy = (w * y * y).sum((1, 2)) / tot - my ** 2
    sxy = (w * x * y).sum((1, 2)) / tot - mx * my
    half_tr, det = 0.5 * (sxx + syy), sxx * syy - sxy ** 2
    root = np.sqrt(np.maximum(half_tr ** 2 - det, 0.0))
    return np.where(half_tr > 0, (half_tr - root) / np.maximum(half_tr + root, 1e-9), 0.0)


def snap(image: np.ndarray, clicks: np.ndarray, nominal_bgr: np.ndarray, radius: int,
         centroid_px: int = 2, field=None, with_faint: bool = False) -> tuple:
    """Dot centres (M, 2) nearest to user ``clicks`` (M, 2) (paper step 1, made robust to a
    click 1-2 px off): within ``radius`` px of the click, the pixel whose 3x3 neighbourhood is
    most shifted toward the chromaticity of the nominal colour ``nominal_bgr`` (M, 3)
    (:func:`.subpixel.chroma_shift` against the surrounding skin), discounted by its distance
    to the click; then the sub-pixel centroid of the dot around it. A dot is found where its
    colour stands out (``SNAP_MIN_FRACTION``) or it is a faint round blob (``SNAP_MIN_CHROMA``,
    ``SNAP_MIN_ROUNDNESS``). Returns the positions (M, 2) and (M,) True where a dot was
    found; a click with no dot near it stays where it is. ``with_faint``: also (M,) True where
    the dot was found only as a faint round blob (a dim mirror image of a full dot)."""
    best, shift, dn, f, i, j = locate_dot(image, clicks, nominal_bgr, radius, field)
    fraction = shift / dn
    # a dot whose colour stands out, or a faint (dim mirror) image that is a round blob of the
    # dot's chromaticity, clear of the noise; not a faint sliver seen edge-on
    faint = (fraction < SNAP_MIN_FRACTION) & (shift >= SNAP_MIN_CHROMA) & (
        _roundness(f, i, j) >= SNAP_MIN_ROUNDNESS)
    found = (fraction >= SNAP_MIN_FRACTION) | faint
    pos, _ = intensity_centroid(image, best, centroid_px, field)
    ok = found & np.isfinite(pos).all(axis=1)
    if with_faint:
        return np.where(ok[:, None], pos, clicks), ok, ok & faint
    return np.where(ok[:, None], pos, clicks), ok
