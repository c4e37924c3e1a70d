"""The simulated operator's parameters: every value with its source.

Values marked "assumed" have no verified source; "verified" means the value or range was read
in the cited source. The model they feed is described in ``docs/operator.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

from sharedgrasp.errors import ConfigError
from sharedgrasp.teleop.devices import VIVE, ViveTrackingSpec

ARCMIN_RAD = math.pi / (180.0 * 60.0)
Display = Literal["stereo", "mono"]


@dataclass(frozen=True)
class PerceptionParams:
    """How the operator perceives the end-effector relative to the goal through the display.

    - ``disparity_precision_rad``: stereo depth-discrimination threshold 1-2 arcmin; 1.5 arcmin
      used (the 1-2 arcmin range was collected for this project from McKee & Taylor 2010 and
      others; not verified: their abstract gives ratios, not arcmin, and their tables were not
      reached). Not changed, but note: Kooi et al. (HFES 2006, abstract read) measured
      stereo acuity through three HMDs of 1.1-2.7 arcmin^-1, i.e. thresholds of about 0.4-0.9
      arcmin, limited by the display's resolution; the robot's camera video adds its own limit.
    - ``stereo_baseline_m``: 63 mm, the ZED Mini's camera baseline (Stereolabs data sheet),
      which also matches the mean human interpupillary distance (Dodgson, SPIE 5291, 2004). The
      robot description is the source of truth for the simulated camera: pass its baseline to
      :class:`SimulatedOperator` (``stereo_baseline_m``), which then overrides this default.
    - ``mono_factor``: McKee & Taylor, J Vis 10(10):5, 2010 (verified): binocular depth
      thresholds beat monocular ones by up to 18x for isolated objects and by "roughly a factor
      of 10" with adjacent objects and texture, as on a table; 10 is used, 18 is the other end of
      the range. No mean bias (Loftus et al., Exp Brain Res 2004). The same paper finds
      stereoscope thresholds of naive observers "far worse" than with real objects, so an HMD's
      stereo may be less precise than ``disparity_precision_rad`` says.
    - ``stereo_bias_fraction``: a small undershoot in depth is reported for stereo viewing
      but its size was not found; 0 (not verified). Wang et al. (arXiv 2505.23310, 2025;
      abstract read) find VR reaches undershoot through the vergence-accommodation conflict and
      a geometric correction improves accuracy by about 30 %, but give no depth bias as a
      fraction of distance.
    - ``across_view_sd_m``: "a few mm" across the line of sight; 2 mm (not verified; no source
      is cited for it, so there was nothing to check).
    - ``orientation_sd_rad``: SD of the perceived gripper orientation error per axis; no source
      found, 2 deg assumed.

    Monocular cues (the LCD display; docs/operator.md, "Monocular viewing"). With one 2-D view
    the absolute depth of the gripper is poor (``mono_factor``), but relative cues are not:
    - Ordinal depth from occlusion: where the gripper and the target overlap in the image,
      which one hides the other tells which is nearer (occlusion is an ordinal cue effective
      at every distance, Cutting & Vishton, in Epstein & Rogers (eds.), Perception of Space and
      Motion, 1995; read, abstract). They overlap when the gripper is seen within
      ``mono_overlap_m`` of the target across the line of sight: 75 mm, the bottle's radius
      (30-32.5 mm) plus half the gripper's 90 mm opening (derived from the geometry).
    - Contact seen in the image: the object seen between the fingers (one finger hides it, it
      hides the other) within ``mono_straddle_m`` of the grasp depth: 15 mm, half of the
      90 mm opening minus the 60 mm bottle (derived); Melmoth & Grant (Exp Brain Res 2006,
      read) and Servos et al. (Vision Res 1992) find the monocular terminal phase longer and
      more cautious, which is what a search on these cues takes.
    - A depth error smaller than the discrimination threshold is not seen, so it is not
      corrected: the depth component of a perceived error below ``depth_sd_m`` (the threshold,
      by definition) counts as reached (McKee & Taylor 2010 measure thresholds; an operator
      cannot correct what it cannot resolve). Stereo keeps its own judgement, unchanged.
    - A vertical gap under a held object is judged from its image length (the object's bottom
      and the surface under it are at nearly the same depth) combined with their depth
      difference by inverse-variance weighting (Landy et al., Vision Res 1995; read), for both
      displays.
    """

    disparity_precision_rad: float = 1.5 * ARCMIN_RAD
    stereo_baseline_m: float = 0.063
    mono_factor: float = 10.0
    stereo_bias_fraction: float = 0.0
    across_view_sd_m: float = 0.002
    orientation_sd_rad: float = math.radians(2.0)
    mono_overlap_m: float = 0.075
    mono_straddle_m: float = 0.015

    def validate(self) -> None:
        if not self.stereo_baseline_m > 0:
            raise ConfigError(
                f"perception.stereo_baseline_m must be positive, got {self.stereo_baseline_m!r}"
            )
        if not self.mono_factor >= 1.0:
            raise ConfigError(
                f"perception.mono_factor must be >= 1 (mono is not better), got {self.mono_factor!r}"
            )
        if not 0.0 < self.mono_straddle_m < self.mono_overlap_m:
            raise ConfigError(
                "perception needs 0 < mono_straddle_m < mono_overlap_m, got "
                f"{self.mono_straddle_m!r} and {self.mono_overlap_m!r}"
            )
        for name in ("disparity_precision_rad", "across_view_sd_m", "orientation_sd_rad"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"perception.{name} must be >= 0, got {getattr(self, name)!r}")

    def depth_sd_m(self, distance_m: float, display: Display) -> float:
        """SD of the perceived depth offset at viewing distance ``distance_m`` [m]."""
        s_z = distance_m**2 * self.disparity_precision_rad / self.stereo_baseline_m
        return s_z if display == "stereo" else self.mono_factor * s_z


@dataclass(frozen=True)
class OperatorParams:
    """Every parameter of the simulated operator, with its source.

    Values marked "assumed" have no verified source; report sensitivity over them.

    Timing
    - ``reaction_time_s``: 0.25-0.35 s from cue to movement start (Card, Moran & Newell, *The
      Psychology of Human-Computer Interaction*, 1983: perceive + decide + act cycles); drawn
      uniformly.
    - ``mental_preparation_s``: 1.35 s, the keystroke-level model's M operator (Card, Moran &
      Newell, CACM 23(7):396-410, 1980; verified), before goals that start a new task phase.
    - ``confirm_press_s``: 0.3-0.5 s verification before pressing or releasing the trigger (range
      collected for this project, not verified: secondary summaries of the Model Human Processor
      give cycle times of about 100 ms perceptual (50-200), 70 ms cognitive and 70 ms motor, one
      perceive-decide-act cycle about 240 ms; the 0.3-0.5 s range itself was not found).
    - ``correction_latency_s``: corrections start 100-150 ms after the error is seen (Elliott et
      al., Neurosci Biobehav Rev 2017; not verified: the abstract, read, describes impulse and
      limb-target control but gives no latency; the full text was not reached).
    - ``video_latency_s``: the operator sees the robot 0.1 s late. Verified range: Pollen
      Robotics, Reachy 2 documentation, "Latency and network insights" (read): glass-to-glass
      video latency 135 ms in a Meta Quest 2 headset and 88 ms on a screen without VR (and 74 ms
      hand-to-gripper) for a VR teleoperated arm; another system than the paper's, so 0.1 s, inside
      the range, stands for both displays.
    - ``trigger_ramp_s``: 0.1 s to pull or release the trigger fully (assumed).

    Movement
    - ``throughput_bit_s``: 3 bit/s, middle of the 2-4 bit/s of 3-D virtual-hand pointing
      (Teather & Stuerzlinger, CHI 2013; Clark et al., IJHCS 2020; not verified: the CHI 2013
      abstract, read, gives no value and the Clark et al. text was not found). Sub-movement
      duration ``T = ID / TP``, ``ID = log2(D / W + 1)`` with W the goal's tolerance diameter:
      ISO 9241-9 throughput has no intercept (Soukoreff & MacKenzie, IJHCS 61, 2004).
    - ``min_submovement_s``: 0.2 s shortest sub-movement (assumed; a Fitts time without
      intercept goes to 0 for tiny corrections).
    - ``motor_noise_along``, ``motor_noise_across``: end-point SD as a fraction of the distance,
      3-8 % along and 1.5-4 % across the movement (Harris & Wolpert 1998 form; van Beers et al.
      2004, Gordon et al., Exp Brain Res 1994; ranges not verified): 5 % and 2.5 %. The form is
      read: Gordon et al. 1994 (part I, abstract) find end-point ellipses elongated along the
      movement, extent variability growing with distance (not linearly) and directional
      variability smaller and proportional to distance; van Beers et al. 2004 (abstract) find
      up to twice the variability in some directions. The percentages were not found.
    - ``motor_noise_floor_m``: 2 mm constant end-point SD per axis, the intercept of the
      speed-accuracy relation W_e = a + b D / MT (Schmidt et al., Psych Rev 1979; not verified:
      the opening pages, read, state the theory; the fitted intercept was not reached).
    - ``motor_noise_rotation``: 5 % of the rotation angle, ``motor_noise_rotation_floor_rad``
      0.5 deg (assumed, by analogy with the translation).
    - ``settle_speed_m_s``: the operator waits until the end-effector is seen moving slower than
      2 cm/s before judging the error (assumed; operators "move and wait" under lag, Ferrell,
      IEEE THFE 1965), at most ``settle_timeout_s`` = 1.5 s (assumed).
    - ``max_submovements``: 30 per goal, a safeguard; the event log reports a goal given up.
    - ``unfollowed_corrections``: after 2 corrections of a goal that the end-effector did not
      follow (the end-effector was seen to move less than half the correction, a shortfall
      beyond three SD of the display's perception error), the
      operator stops correcting that part and accepts it as it is: a person who sees the robot
      not turn with the hand stops winding the wrist (assumed; the number is a safeguard like
      ``max_submovements``, not a measured value). Without it, an orientation the arm cannot
      take winds the hand up by the same error on every correction.

    Buttons
    - ``click_hold_s``: 0.1 s between pressing and releasing in a trigger or button click
      (assumed; key-hold times in typing are of this order, Dhakal et al., CHI 2018; not
      verified: the abstract and introduction, read, give no key-hold duration).
    - ``max_grasp_requests``: 3 trigger clicks in ``assistance`` without the robot taking over
      before the operator aborts the assistance and picks directly (a safeguard, assumed).
    - ``missed_grasp_gap_m``: fingers seen shut to less than 1 cm hold nothing (the bottles are
      6-6.5 cm across): the operator who closed them opens and tries again from the pre-grasp,
      at most ``max_regrasps`` = 3 times per grasp (needs ``observe_gripper``; a safeguard,
      assumed). People see a miss in the view and retry; without it an operator who misjudged
      the depth (most often with the monocular view) would carry an empty gripper to the box.
    - ``release_seen_opening_m``: after clicking to let go of an object the robot holds, the
      operator looks at the fingers at the end of the release's dwell; if they have not moved
      apart by 5 mm, the click did not reach the robot (a device stall, a dropped sample) and
      it clicks again, at most ``max_release_clicks`` = 3 times. 5 mm is a physical bound, not
      a measured value: the fingers open at 2 x 5 cm/s (the robot description's finger
      velocity), so a release that acted has opened them by at least that much within the
      0.5 s dwell unless the object was within 5 mm of the full 9 cm opening. People see the gripper still shut on the object and click again;
      without it, a lost click made the operator count the pick as done while the robot still
      held the object.

    Adaptation to assistance
    - ``assistance_adaptation_picks``: 0 (off, the default: the operator plans every reach as in
      direct control, so the default study stays comparable). With N > 0, after N picks the
      robot grasped and handed back, the operator lets the assistance finish the approach: it
      clicks the trigger as soon as it sees the assistance instead of completing its own reach
      and corrections. Users adapt to an assistance: Aronson & Short, "Intentional user
      adaptation to shared control assistance", HRI 2024 (abstract read: users change their
      control input when assistance is added and describe it as a response to the new dynamics;
      verified qualitatively, no number of trials). How soon is not measured for this task: the
      grip's safety margin is recalibrated "over five trials or less" after the hand's maximum grip
      is restricted (Wang & Bingham, Exp Brain Res 2019, abstract read; corrected: this was
      attributed to Mon-Williams & Bingham 2011, whose abstract has the affordance model but no
      recalibration), a different adaptation of the same order. A population parameter: pass
      ``OperatorParams(assistance_adaptation_picks=N)`` as the population's base.

    Placing
    - ``release_gap_m``: the operator lowers the held object until it is seen within 5 mm of
      the box floor or what is already in the box (at most 10 mm above it) and lets go once it
      is seen still (slower than ``settle_speed_m_s``). No human release-height data were
      found; 5 mm is a physical bound: an upright bottle of radius r with its centre of mass
      at height c tips only if its centre of mass is lifted by ``sqrt(r^2 + c^2) - c`` (5.8 mm
      for the 6 cm bottle, c about 7.5 cm; 6.5 mm for the 6.5 cm one), so a release from lower
      than that cannot tip it even if all the energy of the fall went into rotation, and no
      bounce can leave a box whose walls are 11 cm high.
    - ``max_place_reaims``: an operator who sees the held object hanging outside the box (over
      a wall, pushed aside by what is already in it), or held up with a gap under it that a
      lowering did not close (its bottom caught on the rim or on a neighbour, or the hand
      stopped), or over another object in the box (it would stand on that object's top and
      topple), does not let go there: it lifts the hand back, moves it over the middle of the
      box's largest free space and lowers again, up to 2 times before it lets go anyway. Not a
      measured value: a person does not release an object where it will fall outside the
      container or topple (the task's instruction); 2 bounds the retries like
      ``max_regrasps``.

    Tremor
    - ``tremor_rms_m``: 0.1 mm RMS in 3-D, band ``tremor_band_hz`` 8-12 Hz. Lakie et al., J
      Physiol 593:4411, 2015: "a clear peak between 6 and 12 Hz" (verified); the 8-12 Hz
      component: Elble, Handbook of Clinical Neurophysiology vol. 1, ch. 22, 2003, and Wells et
      al., IEEE SMC 2013 (introduction, read: "commonly in the 8-12 Hz band"). The amplitude range
      0.05-0.2 mm is verified: Wells et al. 2013 (introduction: hand tremor RMS "on the order of
      50-200 um", citing Riviere et al. and others); Riviere, Rader & Khosla, IEEE EMBS 1997
      (abstract): eye surgeons holding an instrument still, 49 um RMS on average (133 um while
      actuating). Those RMS include the slow motion below 2 Hz that the band-passed model leaves
      out, so 0.1 mm in the 8-12 Hz band alone is on the large side.

    Tracker (see :class:`ViveTrackingSpec`): rate, latency, white noise. Niehorster et al. 2017
    (abstract, read again): latency 22 ms and "large changes in offset whenever tracking was
    briefly lost" (verified); precision "high" with no figure in the abstract, so the noise
    ranges in ``RANGE_CHECKS`` stay not verified.
    - ``dropout_rate_hz``: 0.02 losses per second (assumed: no measured rate found).
    - ``dropout_duration_s``: 0.05-0.3 s (assumed).
    - ``reacquire_offset_probability`` 0.5 and ``reacquire_offset_sd_m`` 5 mm per axis: "large
      changes in offset whenever tracking was briefly lost" (Niehorster et al. 2017, verified
      qualitatively; mm to cm, so the numbers are assumed).

    HMD
    - ``p_tracker_hmd``: a seated operator's head, 1.2 m above the tracker floor (assumed).
    """

    reaction_time_s: tuple[float, float] = (0.25, 0.35)
    mental_preparation_s: float = 1.35
    confirm_press_s: tuple[float, float] = (0.3, 0.5)
    correction_latency_s: tuple[float, float] = (0.10, 0.15)
    video_latency_s: float = 0.1
    trigger_ramp_s: float = 0.1
    throughput_bit_s: float = 3.0
    min_submovement_s: float = 0.2
    motor_noise_along: float = 0.05
    motor_noise_across: float = 0.025
    motor_noise_floor_m: float = 0.002
    motor_noise_rotation: float = 0.05
    motor_noise_rotation_floor_rad: float = math.radians(0.5)
    settle_speed_m_s: float = 0.02
    settle_timeout_s: float = 1.5
    max_submovements: int = 30
    unfollowed_corrections: int = 2
    click_hold_s: float = 0.1
    max_grasp_requests: int = 3
    missed_grasp_gap_m: float = 0.01
    max_regrasps: int = 3
    release_seen_opening_m: float = 0.005
    max_release_clicks: int = 3
    release_gap_m: float = 0.005
    max_place_reaims: int = 2
    assistance_adaptation_picks: int = 0
    tremor_rms_m: float = 1e-4
    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    tracker: ViveTrackingSpec = VIVE
    dropout_rate_hz: float = 0.02
    dropout_duration_s: tuple[float, float] = (0.05, 0.3)
    reacquire_offset_probability: float = 0.5
    reacquire_offset_sd_m: float = 0.005
    p_tracker_hmd: tuple[float, float, float] = (0.0, 1.2, 0.0)
    perception: PerceptionParams = field(default_factory=PerceptionParams)

    def validate(self) -> None:
        self.perception.validate()
        self.tracker.validate()
        for name in ("reaction_time_s", "confirm_press_s", "correction_latency_s", "dropout_duration_s"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ConfigError(f"{name} must be an interval 0 <= low <= high, got {(lo, hi)}")
        lo, hi = self.tremor_band_hz
        nyquist = 0.5 * self.tracker.rate_hz
        if not 0.0 < lo < hi < nyquist:
            raise ConfigError(f"tremor_band_hz must satisfy 0 < low < high < {nyquist} Hz, got {(lo, hi)}")
        if self.throughput_bit_s <= 0 or self.min_submovement_s <= 0:
            raise ConfigError("throughput_bit_s and min_submovement_s must be positive")
        if self.unfollowed_corrections < 1:
            raise ConfigError(f"unfollowed_corrections must be >= 1, got {self.unfollowed_corrections}")
        if self.max_submovements < 1:
            raise ConfigError(f"max_submovements must be >= 1, got {self.max_submovements}")
        if not 0.0 < self.missed_grasp_gap_m < 0.05:
            raise ConfigError(f"missed_grasp_gap_m must be in (0, 0.05) m, got {self.missed_grasp_gap_m}")
        if isinstance(self.assistance_adaptation_picks, bool) or not (
            isinstance(self.assistance_adaptation_picks, int) and self.assistance_adaptation_picks >= 0
        ):
            raise ConfigError(
                "assistance_adaptation_picks must be an integer >= 0 (0: no adaptation), "
                f"got {self.assistance_adaptation_picks!r}"
            )
        if self.max_place_reaims < 0:
            raise ConfigError(f"max_place_reaims must be >= 0, got {self.max_place_reaims}")
        if not 0.0 < self.release_gap_m <= 0.05:
            raise ConfigError(f"release_gap_m must be in (0, 0.05] m, got {self.release_gap_m}")
        if self.max_regrasps < 0:
            raise ConfigError(f"max_regrasps must be >= 0, got {self.max_regrasps}")
        if not 0.0 < self.release_seen_opening_m < 0.05:
            raise ConfigError(
                f"release_seen_opening_m must be in (0, 0.05) m, got {self.release_seen_opening_m}"
            )
        if self.max_release_clicks < 0:
            raise ConfigError(f"max_release_clicks must be >= 0, got {self.max_release_clicks}")
        if self.max_grasp_requests < 1:
            raise ConfigError(f"max_grasp_requests must be >= 1, got {self.max_grasp_requests}")
        if not 0.0 <= self.reacquire_offset_probability <= 1.0:
            raise ConfigError(
                f"reacquire_offset_probability must lie in [0, 1], got {self.reacquire_offset_probability}"
            )
        nonneg = (
            "mental_preparation_s",
            "video_latency_s",
            "trigger_ramp_s",
            "click_hold_s",
            "motor_noise_along",
            "motor_noise_across",
            "motor_noise_floor_m",
            "motor_noise_rotation",
            "motor_noise_rotation_floor_rad",
            "settle_speed_m_s",
            "settle_timeout_s",
            "tremor_rms_m",
            "dropout_rate_hz",
            "reacquire_offset_sd_m",
        )
        for name in nonneg:
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def noiseless(self) -> OperatorParams:
        """The same operator without any noise, tremor, dropouts or timing jitter (for tests)."""
        return dataclasses.replace(
            self,
            reaction_time_s=(self.reaction_time_s[0],) * 2,
            confirm_press_s=(self.confirm_press_s[0],) * 2,
            correction_latency_s=(self.correction_latency_s[0],) * 2,
            motor_noise_along=0.0,
            motor_noise_across=0.0,
            motor_noise_floor_m=0.0,
            motor_noise_rotation=0.0,
            motor_noise_rotation_floor_rad=0.0,
            tremor_rms_m=0.0,
            tracker=dataclasses.replace(self.tracker, position_noise_m=0.0, orientation_noise_rad=0.0),
            dropout_rate_hz=0.0,
            perception=dataclasses.replace(
                self.perception, disparity_precision_rad=0.0, across_view_sd_m=0.0, orientation_sd_rad=0.0
            ),
        )


# Ranges reported in the sources cited in OperatorParams, for sensitivity studies (a study should
# sweep these rather than trust the single default). Keys are OperatorParams field names, dotted
# for nested ones; values (low, high) in the field's units. RANGE_CHECKS says, for each, what
# was checked in which source.
LITERATURE_RANGES: dict[str, tuple[float, float]] = {
    "throughput_bit_s": (2.0, 4.0),
    "motor_noise_along": (0.03, 0.08),
    "motor_noise_across": (0.015, 0.04),
    "tremor_rms_m": (0.05e-3, 0.2e-3),
    "video_latency_s": (0.088, 0.135),
    "perception.disparity_precision_rad": (1.0 * ARCMIN_RAD, 2.0 * ARCMIN_RAD),
    "perception.mono_factor": (10.0, 18.0),
    "tracker.position_noise_m": (0.3e-3, 1.0e-3),
    "tracker.orientation_noise_rad": (math.radians(0.01), math.radians(0.05)),
}


@dataclass(frozen=True)
class RangeCheck:
    """What was checked of one literature range: ``verified`` when the range itself was read in
    the source; otherwise what the source was found to say (``note``)."""

    source: str
    verified: bool
    note: str


RANGE_CHECKS: dict[str, RangeCheck] = {
    "throughput_bit_s": RangeCheck(
        "Teather & Stuerzlinger, CHI 2013; Clark et al., IJHCS 2020",
        False,
        "the CHI 2013 abstract reports constant throughput across target depths but no value; the "
        "2-4 bit/s range was not found in the text read; a search for the Clark et al. 2020 text "
        "found other VR pointing studies but not that paper",
    ),
    "motor_noise_along": RangeCheck(
        "Harris & Wolpert, Nature 1998; van Beers et al., J Neurophysiol 2004; Gordon et al., Exp Brain "
        "Res 1994",
        False,
        "the form is read: van Beers et al. (abstract): endpoint ellipses aligned with the movement, some "
        "directions with up to twice the variability of others; Gordon et al. 1994, part I (abstract): "
        "extent variability along the movement grows with distance, not linearly, and is larger than "
        "the directional one. The 3-8 % values were not found",
    ),
    "motor_noise_across": RangeCheck(
        "van Beers et al., J Neurophysiol 2004; Gordon et al., Exp Brain Res 1994",
        False,
        "as motor_noise_along: the anisotropy is read, and Gordon et al. 1994 (abstract) find the "
        "variability across the movement proportional to its extent (a constant angle), which is the "
        "model's form; the 1.5-4 % values were not found",
    ),
    "tremor_rms_m": RangeCheck(
        "Wells et al., IEEE SMC 2013; Riviere, Rader & Khosla, IEEE EMBS 1997; Wade, Gresty & Findley, "
        "Arch Neurol 1982",
        True,
        "read: Wells et al. (introduction): hand tremor RMS 'on the order of 50-200 um' at 8-12 Hz, "
        "citing Riviere et al. and others; Riviere et al. 1997 (abstract): 49 um RMS holding an "
        "instrument still, 133 um actuating. Wade et al. (abstract, 97 normal subjects): 0.0015-0.035 g "
        "peak at about 7 Hz, i.e. about 8-180 um peak displacement. The RMS figures include motion "
        "below 2 Hz, which the model's 8-12 Hz band leaves out",
    ),
    "video_latency_s": RangeCheck(
        "Pollen Robotics, Reachy 2 documentation, 'Latency and network insights'",
        True,
        "read: glass-to-glass video latency 135 ms in a Meta Quest 2 headset, 88 ms on a screen without "
        "VR, hand-to-gripper 74 ms, for a VR teleoperated arm (not the paper's system)",
    ),
    "perception.disparity_precision_rad": RangeCheck(
        "McKee & Taylor, J Vis 2010",
        False,
        "the abstract (read) compares binocular and monocular thresholds but gives no arcmin values; "
        "the 1-2 arcmin range was not checked against their tables (not reached). Kooi et al. "
        "(HFES 2006, abstract) measured HMD stereo acuity 1.1-2.7 arcmin^-1, thresholds of about "
        "0.4-0.9 arcmin: the range may be pessimistic for an HMD; kept, as that is another source",
    ),
    "perception.mono_factor": RangeCheck(
        "McKee & Taylor, J Vis 10(10):5, 2010",
        True,
        "read: binocular thresholds better 'by as much as a factor of 18' in isolation, 'roughly a "
        "factor of 10' with adjacent objects and texture",
    ),
    "tracker.position_noise_m": RangeCheck(
        "Niehorster, Li & Lappe, i-Perception 2017; Bauer et al., Sensors 2021",
        False,
        "Niehorster et al. (abstract read): precision 'high', latency 22 ms, large offset changes "
        "after brief losses (all verified); Bauer et al. (abstract read): reproducibility within a "
        "few mm, systematic effects of several cm. The 0.3-1 mm per axis was not found as such. "
        "Maciejewski (Appl Sci, abstract) finds 0.15 mm random error for a custom SteamVR tracker, "
        "another device",
    ),
    "tracker.orientation_noise_rad": RangeCheck(
        "Niehorster, Li & Lappe, i-Perception 2017",
        False,
        "the 0.01-0.05 deg range was not found in the text read (the abstract gives no figure); "
        "Maciejewski (Appl Sci, abstract) finds 0.008 deg random error for a custom SteamVR tracker, "
        "another device",
    ),
}


def with_values(params: OperatorParams, values: dict[str, float]) -> OperatorParams:
    """A copy of ``params`` with (dotted) fields replaced, e.g. ``{"perception.mono_factor": 18}``."""
    nested: dict[str, dict[str, float]] = {}
    flat: dict[str, float] = {}
    for key, value in values.items():
        head, _, tail = key.partition(".")
        if tail:
            nested.setdefault(head, {})[tail] = value
        else:
            flat[key] = value
    try:
        for head, fields in nested.items():
            flat[head] = dataclasses.replace(getattr(params, head), **fields)
        out = dataclasses.replace(params, **flat)
    except (AttributeError, TypeError) as exc:
        raise ConfigError(f"unknown operator parameter in {sorted(values)}: {exc}") from exc
    out.validate()
    return out
