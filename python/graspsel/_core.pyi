"""Type stubs and user documentation of graspsel's Rust core (``graspsel._core``)."""

from typing import Any, ClassVar, Literal, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "FLATNESS_RESOLUTION",
    "Camera",
    "ClothClip",
    "ClothKernel",
    "Grasp",
    "InputError",
    "Selection",
    "__version__",
    "default_T_base_camera",
    "flatness_map",
    "grasp_at",
    "select",
    "select_report",
]

__version__: str

#: Flatness values are compared on this grid when choosing the flattest candidate, so that
#: values equal up to floating-point noise tie and the (row, column) tie-break decides.
FLATNESS_RESOLUTION: float

class InputError(ValueError):
    """An argument has a wrong value or shape; the message starts with the argument's name.

    Raised from ``graspsel`` (its ``__module__`` is ``"graspsel"``), so it pickles across
    processes with its message and ``arg`` intact.
    """

    #: The name of the argument that is wrong, e.g. ``"depth_scale"``.
    arg: str

@final
class Camera:
    """Pinhole intrinsics in pixels; optical frame x right, y down, z forward.

    Equal by value, hashable, picklable.

    Args:
        fx: focal length along u, in pixels, between 1 and 1e6.
        fy: focal length along v, in pixels, between 1 and 1e6.
        cx: principal point column, within 1e6 pixels of the image origin.
        cy: principal point row, within 1e6 pixels of the image origin.

    Raises:
        InputError: a value out of range or not finite; ``arg`` names it.
    """

    def __new__(cls, fx: float, fy: float, cx: float, cy: float) -> Camera: ...
    @staticmethod
    def from_matrix(K: npt.ArrayLike) -> Camera:
        """From a 3x3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    def matrix(self) -> npt.NDArray[np.float64]:
        """The 3x3 intrinsic matrix K."""
    def to_dict(self) -> dict[str, float]: ...
    def __getnewargs__(self) -> tuple[float, float, float, float]: ...
    def __eq__(self, other: object, /) -> bool: ...
    def __hash__(self) -> int: ...

@final
class Grasp:
    """One grasp, chosen on one image side of the collar. Immutable.

    The pose attributes are ``None`` unless ``select`` was given a camera. Equal by value
    (a NaN flatness equals NaN), picklable, not hashable.
    """

    @property
    def side(self) -> Literal["left", "right"]:
        """The image side of the collar's centre the pixel lies on."""
    @property
    def pixel(self) -> tuple[int, int]:
        """(u, v): column and row."""
    @property
    def flatness(self) -> float:
        """F at the pixel; lower is flatter. NaN for a grasp from ``grasp_at``."""
    @property
    def direction(self) -> tuple[float, float]:
        """(K_cos, K_sin): unit image direction from the inner edge out to the outer edge."""
    @property
    def depth(self) -> float:
        """Metres: the mean valid depth of the 4 neighbours."""
    @property
    def point_camera(self) -> tuple[float, float, float] | None:
        """The grasp point in the camera's optical frame, metres."""
    @property
    def point_base(self) -> tuple[float, float, float] | None:
        """The grasp point in the robot's base frame, metres."""
    @property
    def approach(self) -> tuple[float, float, float] | None:
        """Unit grasp direction d in the base frame, at 45° to base +x (the pose's z axis)."""
    @property
    def pose(self) -> npt.NDArray[np.float64] | None:
        """T_base_gripper, 4x4: z axis = approach, x axis = base x orthogonalised to it."""
    @property
    def quaternion(self) -> tuple[float, float, float, float] | None:
        """The pose's rotation as (x, y, z, w), w >= 0."""
    def to_dict(self) -> dict[str, Any]:
        """Plain Python values, ready for ``json.dump``; a NaN flatness is ``None``."""
    def __eq__(self, other: object, /) -> bool: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]: ...
    __hash__: ClassVar[None]  # type: ignore[assignment]

@final
class Selection:
    """``select_report``'s result: the grasps and what led to them. Equal by value, picklable."""

    @property
    def grasps(self) -> list[Grasp]: ...
    @property
    def left_candidates(self) -> list[Grasp]:
        """Up to ``top_k`` left candidates, best (smallest (F, row, column)) first; the first
        is the left grasp. With ``min_separation``, only candidates at least that far from
        the right grasp."""
    @property
    def right_candidates(self) -> list[Grasp]:
        """Up to ``top_k`` right candidates, best first (as ``left_candidates``)."""
    def candidates(self, side: Literal["left", "right"]) -> list[Grasp]:
        """``left_candidates`` or ``right_candidates``; another side is an ``InputError``."""
    @property
    def top_k(self) -> int:
        """The ``top_k`` the selection was made with."""
    @property
    def min_separation(self) -> int:
        """The ``min_separation`` (pixels) the selection was made with; 0: none."""
    @property
    def radius(self) -> int:
        """The flatness window's half-width in pixels (``radius_cm`` at this frame's scale)."""
    @property
    def margin(self) -> float:
        """The ``margin`` (pixels) the selection was made with; 0: none."""
    @property
    def px_per_cm(self) -> float | None:
        """With sizes in centimetres, the frame's scale: fx / (100 z), z the median valid
        depth of the outer-edge pixels; None otherwise."""
    @property
    def centre(self) -> tuple[float, float] | None:
        """Mean (u, v) of the collar's outer and inner pixels."""
    @property
    def n_outer(self) -> int: ...
    @property
    def n_inner(self) -> int: ...
    @property
    def left(self) -> dict[str, int]:
        """``{"candidates": n, "skipped_no_depth": n}``: candidates with depth, and without."""
    @property
    def right(self) -> dict[str, int]: ...
    @property
    def work(self) -> dict[str, int]:
        """Elementary steps of the core past its one pass over the image: ``column_lookups``,
        ``envelope_sites``, ``grid_cells``, ``window_updates``, ``pair_checks`` (the
        minimum-separation search), ``skip_checks`` (rows counted to leave out stray pixels
        no candidate needs) and their ``total``. A machine-independent cost, which
        follows the number of collar pixels."""
    def to_dict(self) -> dict[str, Any]:
        """Plain Python values; with ``top_k > 1`` also ``left_candidates`` and
        ``right_candidates``, with ``min_separation``, ``margin`` also those values, with
        sizes in centimetres also ``px_per_cm`` and ``radius``."""
    def __eq__(self, other: object, /) -> bool: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]: ...
    __hash__: ClassVar[None]  # type: ignore[assignment]

_Flatness = Literal["paper", "circular"]
_Direction = Literal["paper", "normal"]
_Window = Literal["square", "gaussian"]

def select(
    mask: npt.NDArray[np.integer[Any]],
    depth: npt.NDArray[np.uint16 | np.uint32 | np.float32 | np.float64],
    *,
    camera: Camera | None = None,
    T_base_camera: npt.ArrayLike | None = None,
    depth_scale: float | None = None,
    outer_label: int = 1,
    inner_label: int = 2,
    radius: int = 3,
    min_neighbours: int | None = None,
    flatness: _Flatness = "paper",
    top_k: int = 1,
    min_separation: int = 0,
    margin: float = 0,
    radius_cm: float | None = None,
    min_separation_cm: float | None = None,
    margin_cm: float | None = None,
    direction: _Direction = "paper",
    window: _Window = "square",
    normal_sigma: float | None = None,
    normal_sigma_cm: float | None = None,
) -> list[Grasp]:
    """Chooses at most one grasp per side of the collar, left first (SPEC §2-3).

    Args:
        mask: (H, W) label image of any integer dtype.
        depth: (H, W) depth aligned with the mask; 0 and NaN mean no depth.
        camera: intrinsics; with it the grasps carry 3-D points and poses.
        T_base_camera: 4x4 rigid transform from the optical frame to the robot base; default
            the camera looking along base +x (``default_T_base_camera()``). Off rigid by at
            most 5e-3 (|RᵀR − I|, last row), as a rotation printed to 3 decimals is, it is
            replaced by the nearest rigid transform, with a ``UserWarning`` above 1e-6.
        depth_scale: metres per unit of integer depth, between 1e-6 and 1; default 0.001.
            Float depth is metres: giving a depth_scale with it is an ``InputError``, and so
            is a frame whose median valid depth (in metres) lies outside 0.02-30 m.
        outer_label: the label of the collar's outer edge.
        inner_label: the label of the collar's inner edge.
        radius: half-width r of the (2r+1)x(2r+1) flatness window.
        min_neighbours: fewest other outer pixels in the window for a candidate; default 2r.
        flatness: "paper" (eq. 9) or "circular" (circular variance of the directions).
        top_k: ranked candidates kept per side, at least 1 (``select_report``'s
            ``left_candidates`` / ``right_candidates``); the grasps do not depend on it.
        min_separation: least distance in pixels between the two grasps; 0 (default) leaves
            each side its own flattest candidate. Otherwise the grasps are the left/right pair
            at least this far apart with the smallest sum of F (on the
            ``FLATNESS_RESOLUTION`` grid; ties: the better left, then right candidate), and
            a single grasp, the flatter side's best, when no pair is that far apart.
        margin: candidates at least this many pixels (Euclidean) from every pixel that is
            neither outer nor inner edge rank before all others; a side without one takes
            the best of the others. 0 (default): the paper's rule. On a segmentation the
            band's outside border is its least reliable part, and F is smallest there
            (docs/select.md, "Selection on predicted masks").
        radius_cm: ``radius`` in centimetres on the cloth, turned into pixels per frame at
            fx / (100 z), z the median valid depth of the outer-edge pixels (needs
            ``camera``; ``min_neighbours`` then defaults to 2r of that r).
        min_separation_cm: ``min_separation`` in centimetres, the same way.
        margin_cm: ``margin`` in centimetres, the same way. A size given both in pixels and
            in centimetres is an ``InputError``.
        direction: the direction each outer pixel gives F and its grasp: "paper" (default,
            the offset to the nearest inner pixel) or "normal" (the inner edge's outward
            normal smoothed by a Gaussian of ``normal_sigma``, at the pixel's foot on the
            edge, refined sub-pixel; not quantised by the pixel grid).
        window: "square" (default, the paper's (2r+1)x(2r+1) window) or "gaussian" (weights
            of sigma r/2 out to 1.5r, means over the kernel's whole weight, so pixels off the
            band count as zero vectors and F also grows where the band covers less of the
            window). The candidates are those of the square either way.
        normal_sigma: sigma of the normal's smoothing in pixels, 0.2 to 256; default 1.5.
        normal_sigma_cm: ``normal_sigma`` in centimetres, the same way as ``radius_cm``.
            With ``direction="normal", window="gaussian", flatness="circular",
            radius_cm=4, normal_sigma_cm=0.2, margin_cm=0.6`` the same collar at 480x640 and
            1280x720 gives grasps within 1 cm on the cloth in 92-95 % of sides instead of
            52-65 % (exact labels); the window does most of that (docs/select.md,
            "Direction field"). Not ``Pipeline``'s default: its trial success was not better.

    Raises:
        InputError: a wrong shape or value; the message and ``arg`` name the argument.
        TypeError: an argument of the wrong type or dtype.
    """

def select_report(
    mask: npt.NDArray[np.integer[Any]],
    depth: npt.NDArray[np.uint16 | np.uint32 | np.float32 | np.float64],
    *,
    camera: Camera | None = None,
    T_base_camera: npt.ArrayLike | None = None,
    depth_scale: float | None = None,
    outer_label: int = 1,
    inner_label: int = 2,
    radius: int = 3,
    min_neighbours: int | None = None,
    flatness: _Flatness = "paper",
    top_k: int = 1,
    min_separation: int = 0,
    margin: float = 0,
    radius_cm: float | None = None,
    min_separation_cm: float | None = None,
    margin_cm: float | None = None,
    direction: _Direction = "paper",
    window: _Window = "square",
    normal_sigma: float | None = None,
    normal_sigma_cm: float | None = None,
) -> Selection:
    """``select``, returning the grasps with the ranked candidates per side, the collar's centre
    and per-side candidate counts."""

def flatness_map(
    mask: npt.NDArray[np.integer[Any]],
    *,
    outer_label: int = 1,
    inner_label: int = 2,
    radius: int = 3,
    min_neighbours: int | None = None,
    flatness: _Flatness = "paper",
    margin: float = 0,
    direction: _Direction = "paper",
    window: _Window = "square",
    normal_sigma: float | None = None,
) -> npt.NDArray[np.float64]:
    """F at every candidate outer pixel, NaN elsewhere: float64 (H, W), for plots and debugging."""

def grasp_at(
    depth: npt.NDArray[np.uint16 | np.uint32 | np.float32 | np.float64],
    u: int,
    v: int,
    direction: tuple[float, float] | npt.ArrayLike,
    *,
    camera: Camera | None = None,
    T_base_camera: npt.ArrayLike | None = None,
    depth_scale: float | None = None,
    side: Literal["left", "right"] = "left",
    search_radius: int = 0,
) -> Grasp | None:
    """The grasp ``select`` would build at pixel (u, v) with outward image direction
    ``direction``.

    Args:
        depth: (H, W) depth image; 0 and NaN mean no depth.
        u: pixel column.
        v: pixel row.
        direction: (K_cos, K_sin), any finite non-zero length (it is normalised).
        camera: intrinsics; with it the grasp carries its 3-D point and pose.
        T_base_camera: as for ``select``.
        depth_scale: as for ``select`` (integer depth only; default 0.001).
        side: the label the grasp carries, "left" or "right".
        search_radius: when no 4-neighbour of (u, v) has depth, the depth of the nearest valid
            pixel within this Euclidean distance (the smallest (squared distance, row,
            column)); 0 turns the search off.

    Returns:
        The grasp at (u, v) (``flatness`` NaN: no window is evaluated), or None when no depth
        was found.

    Raises:
        InputError: a pixel outside the image, a zero or non-finite direction, or any value
            ``select`` refuses; ``arg`` names it.
        TypeError: an argument of the wrong type or dtype.
    """

def default_T_base_camera() -> npt.NDArray[np.float64]:
    """SPEC §1's default: base x = optical z, base y = -optical x, base z = -optical y."""

# The compiled cloth step (src/cloth.rs) of the scenes' drape and the simulated trial; used
# through graspsel.synth.cloth.Kernel and Clip, which build them from a ClothModel.

@final
class ClothClip:
    """The hanger's clip of the simulated trial; ``seated`` changes as vertices leave it."""

    def __new__(
        cls,
        hang: npt.NDArray[np.int64],
        seats: npt.NDArray[np.float64],
        edges: npt.NDArray[np.int64],
        edge_rest: npt.NDArray[np.float64],
        lip: float,
        pull: float,
        n: int,
    ) -> ClothClip: ...
    @property
    def seated(self) -> npt.NDArray[np.bool_]: ...

@final
class ClothKernel:
    """A ``graspsel.synth.cloth.ClothModel`` compiled, with the cloth step."""

    def __new__(
        cls,
        triangles: npt.NDArray[np.int64],
        inv_mass: npt.NDArray[np.float64],
        colours: list[tuple[npt.NDArray[np.int64], npt.NDArray[np.int64],
                            npt.NDArray[np.float64], npt.NDArray[np.float64]]],
        bending: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64],
                       npt.NDArray[np.float64], npt.NDArray[np.float64]],
        exclude: npt.NDArray[np.int64],
        thickness: float,
    ) -> ClothKernel: ...
    @property
    def n(self) -> int: ...
    def contacts(self, x: npt.NDArray[np.float64], radius: float) -> npt.NDArray[np.int64]: ...
    def step(
        self,
        x: npt.NDArray[np.float64],
        v: npt.NDArray[np.float64],
        *,
        pinned: npt.NDArray[np.int64],
        pinned_pos: npt.NDArray[np.float64],
        capsules: npt.NDArray[np.float64],
        tether_anchors: npt.NDArray[np.int64] | None = None,
        tether_table: npt.NDArray[np.float64] | None = None,
        clip: ClothClip | None = None,
        dt: float = ...,
        substeps: int = 5,
        iterations: int = 2,
        damping: float = 0.02,
        friction: tuple[float, float] | None = None,
        prestabilize: bool = False,
        detect_every_substep: bool = False,
        mass_weighted_contacts: bool = False,
        self_collision: bool = True,
        conserve_momentum: bool = False,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
