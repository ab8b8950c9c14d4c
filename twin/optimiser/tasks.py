"""What the robot must do on one path: the primary task and its free degrees of freedom.

The robot holds the shoe; the tools stand still (ABB's stationary tool with a robot-held
work object). At every point of a path the primary task puts the target on the tool's
contact point (TCP), pressed in by the pressing depth along the contact normal, with the
tool's z axis against the path's normal. What is left free (paper section 7):

- `roll` (psi): turning the tool about its axis; free for the sponge and the spray gun,
  which are round; for a roller it is the felt's axis and stays where the template puts
  it (0 or a half turn: a roller is symmetric);
- `contact` (phi): where on the felt roller's circumference the contact lies, the
  angle about the roller's axis from the nominal contact (paper fig. 9, section 8);
- `tilt_x`, `tilt_y` (alpha, beta): the orientation tolerance the step allows;
- `offset_x`, `offset_y`, `offset_z` (u, v, w): the contact moved in the tool's frame. On
  a sponge, where on its flat face the contact lies (u, v within half its radius: the
  shoe's contact patch does not depend on it); on the spray gun, the stand-off (w within
  the gun's `standoff_tolerance`, default 3 cm). Both extend the paper's variable TCP to
  tools whose contact is not one point.

Frames, for point i: `G_i` is the tool frame wanted in the shoe's frame (z into the
shoe, against the normal; y the template's y, across the travel, the felt's axis);
with the free parameters s = (psi, phi, alpha, beta, u, v, w) the tool frame in the shoe is
`G_i Rz(psi) Rx(alpha) Ry(beta)`, the contact frame in the base `C(phi, u, v, w)`, and

    T_base_shoe = C(phi) (G_i Rz(psi) Rx(alpha) Ry(beta))^-1,   T_base_flange = T_base_shoe T_shoe_flange.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from twin.cell import Cell
from twin.geometry import invert
from twin.optimiser.errors import StepError
from twin.paths import ProjectedPath, path_frames

__all__ = [
    "METHODS",
    "PARAMS",
    "N_PARAMS",
    "MAX_TOLERANCE_DEG",
    "StepSpec",
    "ToolContact",
    "PathTask",
    "pressing_depth_m",
    "default_tilt_deg",
    "tool_contact",
    "path_task",
]

METHODS = ("paper", "fixed-tcp", "dls")
PARAMS = ("roll", "contact", "tilt_x", "tilt_y", "offset_x", "offset_y", "offset_z")
ROLL, CONTACT, TILT_X, TILT_Y, OFFSET_X, OFFSET_Y, OFFSET_Z = range(7)
N_PARAMS = len(PARAMS)
FACE_FRACTION = 0.5  # a sponge's contact stays within this fraction of its radius from the centre
FELT_EDGE_M = 0.015  # [m] a roller's contact stays this far inside the felt's edges
DEFAULT_STANDOFF_TOLERANCE = 0.03  # [m] the spray gun's stand-off may vary this much
MAX_TOLERANCE_DEG = 30.0  # the macro-language's `tilt=` (CONTRACT.md section 4): 0 to 30 degrees
DEFAULT_TILT_DEG = {"roller": 5.0, "sponge": 10.0, "spray": 15.0}  # a tool's default unless it says `tilt_deg`


@dataclass(frozen=True)
class StepSpec:
    """One contact step of a plan, as the optimiser needs it (no plan objects: `twin` stands alone).

    `index` is the step's position in the plan (module names use it); `paths` the
    projected templates in the order the robot runs them; `force_n` the pressing force
    (None: no pressing); `speed_mm_s` the speed along the path (None: the cell's
    `motion.path_speed`); `zone_mm` the RAPID zone between points;
    `orientation_tolerance_deg` how far the tool may turn off the template's axis (0 to
    `MAX_TOLERANCE_DEG`; the step's `tilt=`, else the tool's `default_tilt_deg`).
    """

    index: int
    step: str
    tool: str
    force_n: float | None
    paths: tuple[ProjectedPath, ...]
    speed_mm_s: float | None = None
    zone_mm: float = 1.0
    orientation_tolerance_deg: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "paths", tuple(self.paths))
        if self.force_n is not None and not (0.0 <= float(self.force_n) <= 1000.0):
            raise StepError(self.index, "force_n", self.force_n, "0 to 1000 N, or None")
        if self.speed_mm_s is not None and not (0.0 < float(self.speed_mm_s) <= 2000.0):
            raise StepError(self.index, "speed_mm_s", self.speed_mm_s, "0 < speed <= 2000 mm/s, or None")
        if not 0.0 <= float(self.zone_mm) <= 100.0:
            raise StepError(self.index, "zone_mm", self.zone_mm, "0 (fine) to 100 mm")
        if not 0.0 <= float(self.orientation_tolerance_deg) <= MAX_TOLERANCE_DEG:
            raise StepError(
                self.index,
                "orientation_tolerance_deg",
                self.orientation_tolerance_deg,
                f"0 to {MAX_TOLERANCE_DEG:g} degrees (the macro-language's tilt=)",
            )
        for p in self.paths:
            if not isinstance(p, ProjectedPath):
                raise StepError(self.index, "paths", type(p).__name__, "twin.paths.ProjectedPath objects")


def pressing_depth_m(cell: Cell, tool: str, force_n: float | None) -> float:
    """[m] how far the shoe is pressed into the tool: force / compliance (paper section 3).

    0 for the spray gun; without a force, the tool's `depth_mm` (a sponge: 2 mm, as the
    plan compiler assumes; a roller: 0).
    """
    t = cell.tool(tool)
    if t.kind == "spray":
        return 0.0
    if force_n is None:
        return float(t.params.get("depth_mm", 2.0 if t.kind == "sponge" else 0.0)) / 1000.0
    return max(float(force_n), 0.0) / t.compliance_n_per_mm / 1000.0


def default_tilt_deg(cell: Cell, tool: str) -> float:
    """[deg] how far `tool` may turn off a template's axis on a step that does not say `tilt=`.

    The tool's `tilt_deg` in config, else `DEFAULT_TILT_DEG` by kind (cell.toml gives the reasons).
    """
    t = cell.tool(tool)
    value = float(t.params.get("tilt_deg", DEFAULT_TILT_DEG.get(t.kind, 0.0)))
    if not 0.0 <= value <= MAX_TOLERANCE_DEG:
        raise StepError(-1, f"{tool} tilt_deg", value, f"0 to {MAX_TOLERANCE_DEG:g} degrees")
    return value


@dataclass(frozen=True)
class ToolContact:
    """The contact frames a tool offers, pressed in by `depth_m`, in the robot base frame.

    A roller's contact can lie anywhere on its circumference inside its usable arc
    `arc` = (lower, upper) about the nominal contact (`twin.cell.Tool.contact_arc_rad`, from
    the machine's hood, duct and wax unit) (the frame turned by phi about the roller's axis, y); other tools
    have one contact frame.
    """

    name: str
    kind: str
    T_base_contact: np.ndarray  # nominal, unpressed (cell.T_base_contact)
    radius_m: float
    depth_m: float
    arc: tuple[float, float]
    width_m: float
    standoff_tolerance_m: float = 0.0

    @property
    def is_roller(self) -> bool:
        return self.kind == "roller"

    @property
    def arc_rad(self) -> float:
        """[rad] the larger of the usable arc's two sides (0 for tools other than rollers)."""
        return float(max(-self.arc[0], self.arc[1]))

    @property
    def axis(self) -> np.ndarray:
        """The roller's axis in the base (the contact frame's y)."""
        return self.T_base_contact[:3, 1].copy()

    @property
    def centre(self) -> np.ndarray:
        """The roller's centre on its axis below the nominal contact (the contact point for other tools)."""
        T = self.T_base_contact
        return T[:3, 3] - (self.radius_m if self.is_roller else 0.0) * T[:3, 2]

    def frames(self, phi: np.ndarray) -> np.ndarray:
        """(N, 4, 4) pressed contact frames at circumference angles phi (N,) [rad] (0 for other tools)."""
        phi = np.asarray(phi, dtype=float)
        n = phi.shape[0]
        R0 = self.T_base_contact[:3, :3]
        c, s = np.cos(phi), np.sin(phi)
        Ry = np.zeros((n, 3, 3))
        Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = c, s, 1.0, -s, c
        T = np.zeros((n, 4, 4))
        T[:, :3, :3] = R0[None] @ Ry
        z = T[:, :3, 2]
        if self.is_roller:
            T[:, :3, 3] = self.centre[None] + (self.radius_m - self.depth_m) * z
        else:
            T[:, :3, 3] = self.T_base_contact[:3, 3][None] - self.depth_m * z
        T[:, 3, 3] = 1.0
        return T


def tool_contact(cell: Cell, tool: str, depth_m: float) -> ToolContact:
    t = cell.tool(tool)
    radius = t.radius_mm / 1000.0
    if t.kind == "roller" and depth_m >= radius:
        raise StepError(-1, "pressing depth [mm]", round(depth_m * 1000, 3), f"less than the radius {t.radius_mm} mm")
    arc = t.contact_arc_rad() if t.kind == "roller" else (0.0, 0.0)
    return ToolContact(
        name=tool,
        kind=t.kind,
        T_base_contact=cell.T_base_contact(tool),
        radius_m=radius,
        depth_m=float(depth_m),
        arc=arc,
        width_m=float(t.params.get("width_mm", 2.0 * t.radius_mm)) / 1000.0,
        standoff_tolerance_m=float(t.params.get("standoff_tolerance", DEFAULT_STANDOFF_TOLERANCE))
        if t.kind == "spray" else 0.0,
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) a x b row by row, by components (np.cross's set-up costs more than the product on a few hundred rows)."""
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    n = a.shape[0]
    R = np.zeros((n, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[:, axis, axis] = 1.0
    R[:, i, i], R[:, j, j], R[:, i, j], R[:, j, i] = c, c, -s, s
    return R


def _rz_rx_ry(psi: np.ndarray, alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """(N, 3, 3) Rz(psi) Rx(alpha) Ry(beta) in closed form (three batched products cost more on every trial step)."""
    cp, sp, ca, sa, cb, sb = np.cos(psi), np.sin(psi), np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    R = np.empty((len(psi), 3, 3))
    # the columns of Rz Rx: (cp, sp, 0), (-sp ca, cp ca, sa), (sp sa, -cp sa, ca); then Ry mixes the first and last
    R[:, 0, 0] = cp * cb - sp * sa * sb
    R[:, 1, 0] = sp * cb + cp * sa * sb
    R[:, 2, 0] = -ca * sb
    R[:, 0, 1] = -sp * ca
    R[:, 1, 1] = cp * ca
    R[:, 2, 1] = sa
    R[:, 0, 2] = cp * sb + sp * sa * cb
    R[:, 1, 2] = sp * sb - cp * sa * cb
    R[:, 2, 2] = ca * cb
    return R


@dataclass(frozen=True, eq=False)
class PathTask:
    """One path on one tool: desired tool frames in the shoe and which parameters are free.

    `s` arrays are (N, 7): roll, contact, tilt_x, tilt_y [rad], offset_x, _y, _z [m]; `free`
    masks the columns the optimiser may change; `lower`/`upper` bound them.
    """

    name: str
    tool: ToolContact
    points: np.ndarray  # (N, 3) targets, shoe frame
    normals: np.ndarray  # (N, 3) outward, the direction the tool's z must be against (shoe frame)
    R_shoe_tool: np.ndarray  # (N, 3, 3) G_i's rotation
    T_shoe_flange: np.ndarray
    free: np.ndarray  # (7,) bool
    lower: np.ndarray  # (7,)
    upper: np.ndarray  # (7,)
    spacing: float = 0.0
    roll_choices: tuple[float, ...] = field(default=(0.0,))
    surface_normals: np.ndarray | None = None  # (N, 3) the shoe's true outward normals (None: `normals`)
    tolerance_rad: float = 0.0  # how far the tool's z may turn off `axes`

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, idx: np.ndarray) -> PathTask:
        """The same task on some of its points only."""
        return replace(self, points=self.points[idx], normals=self.normals[idx], R_shoe_tool=self.R_shoe_tool[idx],
                       surface_normals=None if self.surface_normals is None else self.surface_normals[idx])

    @property
    def axes(self) -> np.ndarray:
        """(N, 3) the direction the tool presses along, as the template's angles make it (shoe frame)."""
        return -self.normals

    @property
    def true_normals(self) -> np.ndarray:
        """(N, 3) the surface's outward unit normals at the targets (shoe frame)."""
        return self.normals if self.surface_normals is None else self.surface_normals

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    def tool_rotation(self, s: np.ndarray) -> np.ndarray:
        """(N, 3, 3) the tool frame in the shoe with the free rotations applied."""
        return self.R_shoe_tool @ _rz_rx_ry(s[:, ROLL], s[:, TILT_X], s[:, TILT_Y])

    def contact_frames(self, s: np.ndarray) -> np.ndarray:
        C = self.tool.frames(s[:, CONTACT])
        off = s[:, OFFSET_X:]
        if np.any(off):
            C[:, :3, 3] += np.einsum("nij,nj->ni", C[:, :3, :3], off)
        return C

    def shoe_poses(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_shoe, T_base_contact used), both (N, 4, 4)."""
        C = self.contact_frames(s)
        Rg = self.tool_rotation(s)
        R_bs = C[:, :3, :3] @ Rg.transpose(0, 2, 1)
        T = np.zeros_like(C)
        T[:, :3, :3] = R_bs
        T[:, :3, 3] = C[:, :3, 3] - np.einsum("nij,nj->ni", R_bs, self.points)
        T[:, 3, 3] = 1.0
        return T, C

    def flange_poses(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_flange, T_base_contact used), both (N, 4, 4)."""
        T_bs, C = self.shoe_poses(s)
        return T_bs @ self.T_shoe_flange, C

    def twists(self, s: np.ndarray, T_base_flange: np.ndarray, C: np.ndarray) -> np.ndarray:
        """(N, 6, 7) the flange's twist (v of its origin, omega; base frame) per unit of each parameter.

        The roll and the tilts turn the shoe about the contact point, about the contact frame's
        axes Ry(-beta) Rx(-alpha) z, Ry(-beta) x and y (negated: the shoe turns, not the tool), in
        closed form; the contact angle turns it about the roller's axis through its centre; the
        offsets translate it with the contact.
        """
        n = len(s)
        out = np.zeros((n, 6, N_PARAMS))
        pf = T_base_flange[:, :3, 3]
        Rc, pc = C[:, :3, :3], C[:, :3, 3]
        ca, sa = np.cos(s[:, TILT_X]), np.sin(s[:, TILT_X])
        cb, sb = np.cos(s[:, TILT_Y]), np.sin(s[:, TILT_Y])
        x, y, z = Rc[:, :, 0], Rc[:, :, 1], Rc[:, :, 2]  # the contact frame's axes (N, 3)
        turns = {ROLL: -((-sb * ca)[:, None] * x + sa[:, None] * y + (cb * ca)[:, None] * z),
                 TILT_X: -(cb[:, None] * x + sb[:, None] * z),
                 TILT_Y: -y}
        lever = pf - pc
        for k, w in turns.items():
            out[:, 3:, k] = w
            out[:, :3, k] = _cross(w, lever)
        if self.tool.is_roller:
            out[:, 3:, CONTACT] = self.tool.axis
            out[:, :3, CONTACT] = _cross(np.broadcast_to(self.tool.axis, pf.shape), pf - self.tool.centre[None])
        out[:, :3, OFFSET_X:] = Rc  # the offsets translate the shoe with the contact
        return out


def path_task(
    cell: Cell,
    path: ProjectedPath,
    tool: ToolContact,
    method: str,
    tolerance_deg: float = 0.0,
) -> PathTask:
    """The task of running `path` on `tool` with a method's free parameters."""
    roll, pitch, yaw = path.rpy_for(tool.name)
    if tool.is_roller and (roll or pitch):
        # a felt roller presses along the normal (a tilted axis digs its edge into the shoe): only the yaw,
        # the felt's direction across the path, applies; the template's tilt is for the sponge and the gun
        R = path_frames(path.points, path.normals, (0.0, 0.0, yaw))
    else:
        R = path.frames(tool.name)  # z the (turned) outward normal, x along the travel
    flip = np.diag([-1.0, 1.0, -1.0])
    free = np.zeros(N_PARAMS, dtype=bool)
    lower = np.zeros(N_PARAMS)
    upper = np.zeros(N_PARAMS)
    if tool.is_roller:
        roll_choices: Sequence[float] = (0.0, np.pi)  # a roller is symmetric about its middle
        if method == "paper":
            free[CONTACT] = True
            lower[CONTACT], upper[CONTACT] = tool.arc
            across = max(tool.width_m / 2.0 - FELT_EDGE_M, 0.0)
            if across > 0.0:  # the contact may slide along the felt's width, away from its edges
                free[OFFSET_Y] = True
                lower[OFFSET_Y], upper[OFFSET_Y] = -across, across
    else:
        roll_choices = tuple(np.linspace(-np.pi, np.pi, 12, endpoint=False))
        if method != "dls":
            free[ROLL] = True
            lower[ROLL], upper[ROLL] = -np.inf, np.inf
        if method == "paper" and tool.kind == "sponge":
            free[[OFFSET_X, OFFSET_Y]] = True
            lower[[OFFSET_X, OFFSET_Y]] = -FACE_FRACTION * tool.radius_m
            upper[[OFFSET_X, OFFSET_Y]] = FACE_FRACTION * tool.radius_m
        if method == "paper" and tool.kind == "spray" and tool.standoff_tolerance_m > 0.0:
            free[OFFSET_Z] = True
            lower[OFFSET_Z], upper[OFFSET_Z] = -tool.standoff_tolerance_m, tool.standoff_tolerance_m
    tol = np.radians(tolerance_deg)
    if tol > 0.0 and method != "dls":
        free[[TILT_X, TILT_Y]] = True
        lower[[TILT_X, TILT_Y]], upper[[TILT_X, TILT_Y]] = -tol, tol
    return PathTask(
        name=path.name,
        tool=tool,
        points=np.asarray(path.points, dtype=float),
        normals=R[:, :, 2].copy(),
        R_shoe_tool=R @ flip,
        T_shoe_flange=invert(cell.T_flange_shoe()),
        free=free,
        lower=lower,
        upper=upper,
        spacing=float(path.spacing),
        roll_choices=tuple(float(r) for r in roll_choices),
        surface_normals=np.asarray(path.normals, dtype=float),
        tolerance_rad=float(tol) if method != "dls" else 0.0,
    )
