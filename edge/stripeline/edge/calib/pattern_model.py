"""Pattern modelling of calibration markers (paper 002): replace noisy marker positions by a one-view model.

The paper models the rays from a projection centre C through the designed pattern's points, cuts them
with a plane ax+by+cz=1, picks the plane whose centre-to-point distances best match the captured
markers (a grid search over a, b, c in [-50, 50]: 10^6 evaluations), registers the modelled points to
the captured ones by least squares (a transformation matrix A: a similarity, as Step 4 compares distances) and searches C nearby.
`paper_pattern_model` implements exactly that.

A central projection of one plane onto another followed by a similarity is a plane projective
transformation (a homography, 8 degrees of freedom): C is a camera centre, the plane an image plane,
the similarity a focal length, principal point and roll; every view of a board by a square-pixel
pinhole camera arises so. `fit_homography` therefore minimises the same registration error over the same family of
models directly, by normalised DLT and Gauss-Newton: no grid, no quantisation of a, b, c, and
three to four orders of magnitude faster (bench/bench_calib.py measures both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


# ---- least-squares solver ------------------------------------------------------------------------

def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    q = p @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3]


def _normaliser(points: np.ndarray) -> np.ndarray:
    centre = points.mean(axis=0)
    scale = np.sqrt(2.0) / max(np.mean(np.linalg.norm(points - centre, axis=1)), 1e-12)
    return np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1.0]])


def fit_homography(design: np.ndarray, captured: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Least-squares homography design -> captured (geometric error), from >= 4 points in general position."""
    design = np.asarray(design, dtype=np.float64).reshape(-1, 2)
    captured = np.asarray(captured, dtype=np.float64).reshape(-1, 2)
    if len(design) < 4 or len(design) != len(captured):
        raise ValueError("pattern modelling needs >= 4 matched marker positions")
    t_d, t_c = _normaliser(design), _normaliser(captured)
    x = design @ t_d[:2, :2].T + t_d[:2, 2]
    y = captured @ t_c[:2, :2].T + t_c[:2, 2]
    n = len(x)
    one, zero = np.ones(n), np.zeros(n)
    # Normalised DLT (Hartley): the algebraic solution is the start of the geometric refinement.
    a = np.zeros((2 * n, 9))
    a[0::2] = np.column_stack([x[:, 0], x[:, 1], one, zero, zero, zero, -y[:, 0] * x[:, 0], -y[:, 0] * x[:, 1], -y[:, 0]])
    a[1::2] = np.column_stack([zero, zero, zero, x[:, 0], x[:, 1], one, -y[:, 1] * x[:, 0], -y[:, 1] * x[:, 1], -y[:, 1]])
    # The null vector of A from the 9x9 normal matrix: same answer as the SVD of A in the normalised
    # frame, and no (2N x 2N) U factor is formed.
    h = np.linalg.eigh(a.T @ a)[1][:, 0]
    h = h / h[8]
    p = h[:8].copy()
    for _ in range(iterations):
        # Gauss-Newton on the reprojection error in the normalised frame (h33 fixed to 1).
        num_u = p[0] * x[:, 0] + p[1] * x[:, 1] + p[2]
        num_v = p[3] * x[:, 0] + p[4] * x[:, 1] + p[5]
        w = p[6] * x[:, 0] + p[7] * x[:, 1] + 1.0
        u, v = num_u / w, num_v / w
        r = np.concatenate([u - y[:, 0], v - y[:, 1]])
        j = np.zeros((2 * n, 8))
        j[:n, 0], j[:n, 1], j[:n, 2] = x[:, 0] / w, x[:, 1] / w, 1 / w
        j[n:, 3], j[n:, 4], j[n:, 5] = x[:, 0] / w, x[:, 1] / w, 1 / w
        j[:n, 6], j[:n, 7] = -u * x[:, 0] / w, -u * x[:, 1] / w
        j[n:, 6], j[n:, 7] = -v * x[:, 0] / w, -v * x[:, 1] / w
        # Normal equations: 8x8, well conditioned in the normalised frame, far cheaper than an SVD per step.
        step = np.linalg.solve(j.T @ j, -(j.T @ r))
        p += step
        if np.max(np.abs(step)) < 1e-9:
            break
    hn = np.append(p, 1.0).reshape(3, 3)
    out = np.linalg.inv(t_c) @ hn @ t_d
    return out / out[2, 2]


def model_points(design: np.ndarray, captured: np.ndarray) -> np.ndarray:
    """The captured markers replaced by their least-squares pattern model."""
    return apply_homography(fit_homography(design, captured), design)


# ---- the paper's method ------------------------------------------------------------------------

@dataclass
class PaperModel:
    points: np.ndarray  # modelled marker positions, registered to the captured ones (N, 2)
    plane: np.ndarray  # (a, b, c) chosen by the grid search
    centre: np.ndarray  # projection centre C (pattern-normalised units)
    mse_initial: np.ndarray  # (x, y) MSE modelled vs captured with the initial centre
    mse: np.ndarray  # (x, y) MSE after the centre search
    evaluations: int


def _centre_index(design: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(design - design.mean(axis=0), axis=1)))


def _plane_costs(planes: np.ndarray, dvec: np.ndarray, centre: np.ndarray, k0: int, d_cap: np.ndarray) -> np.ndarray:
    """Step 4 for many planes at once: sum |s d_model - d_captured| (s: best scale), inf if invalid."""
    g = 1.0 - planes @ centre  # (M,)
    q = planes @ dvec.T  # (M, N): n . (P_i - C)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = g[:, None] / q
        t0 = t[:, k0:k0 + 1]
        # |X_i - X_0|^2 with X_i = C + t_i (P_i - C) and P_0 at the origin: expanded so no (M, N, 3) array is needed.
        sq = t * t * np.sum(dvec ** 2, axis=1) + 2 * t * t0 * (dvec @ centre) + t0 * t0 * (centre @ centre)
        dm = np.sqrt(np.clip(sq, 0, None))
        scale = (dm @ d_cap) / np.sum(dm * dm, axis=1)
        cost = np.sum(np.abs(scale[:, None] * dm - d_cap), axis=1)
    valid = np.all(np.isfinite(t) & (t > 0), axis=1)
    return np.where(valid & np.isfinite(cost), cost, np.inf)


def _model_and_register(plane, centre, pattern3, captured):
    dvec = pattern3 - centre
    t = (1.0 - plane @ centre) / (dvec @ plane)
    pts = centre + t[:, None] * dvec
    # In-plane 2-D coordinates, then the least-squares similarity registration A onto the captured points
    # (a similarity because Step 4 matched distances, which only a similarity keeps up to scale).
    normal = plane / np.linalg.norm(plane)
    u = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    local = np.column_stack([pts @ u, pts @ v])
    modelled = _register_similarity(local, captured)
    return modelled, np.mean((modelled - captured) ** 2, axis=0)


def _register_similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """src mapped onto dst by the least-squares rotation, reflection allowed, scale and shift (Umeyama)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    u, sig, vt = np.linalg.svd(a.T @ b)
    rot = u @ vt  # src -> dst rotation (or reflection: the modelled plane's handedness is arbitrary)
    scale = np.sum(sig) / np.sum(a * a)
    return md + scale * (a @ rot)


def paper_grid_search(design, captured, centre, plane_range=50.0, plane_steps=100, chunk=10000):
    """Steps 1-5: the plane (a, b, c) on a plane_steps^3 grid minimising the distance mismatch."""
    design = np.asarray(design, dtype=np.float64)
    captured = np.asarray(captured, dtype=np.float64)
    k0 = _centre_index(design)
    pattern3 = np.column_stack([design - design[k0], np.zeros(len(design))])
    radius = np.max(np.linalg.norm(pattern3, axis=1))
    pattern3 /= radius
    d_cap = np.linalg.norm(captured - captured[k0], axis=1)
    axis = np.linspace(-plane_range, plane_range, plane_steps)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    dvec = pattern3 - centre
    best_cost, best = np.inf, None
    for start in range(0, len(grid), chunk):
        block = grid[start:start + chunk]
        costs = _plane_costs(block, dvec, centre, k0, d_cap)
        i = int(np.argmin(costs))
        if costs[i] < best_cost:
            best_cost, best = costs[i], block[i]
    if best is None:
        raise ValueError("no plane in the search range cuts all the modelled rays")
    return best, pattern3, len(grid)


def paper_pattern_model(design, captured, *, plane_range=50.0, plane_steps=100, centre_distance=4.0,
                        centre_range=5, centre_step=0.5) -> PaperModel:
    """The paper's method: grid search of the plane, similarity registration, search of the centre."""
    captured = np.asarray(captured, dtype=np.float64)
    centre0 = np.array([0.0, 0.0, -centre_distance])  # in pattern radii, on the pattern's axis
    plane, pattern3, evaluations = paper_grid_search(design, captured, centre0, plane_range, plane_steps)
    modelled, mse0 = _model_and_register(plane, centre0, pattern3, captured)
    best = (float(np.sum(mse0)), modelled, mse0, centre0, plane)
    offsets = np.arange(-centre_range, centre_range + 1) * centre_step
    # For each nearby centre the plane is re-searched on the grid's own step, around the best one so far.
    step = 2 * plane_range / (plane_steps - 1)
    local = np.stack(np.meshgrid(*[np.arange(-2, 3) * step] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    k0 = _centre_index(np.asarray(design, dtype=np.float64))
    d_cap = np.linalg.norm(captured - captured[k0], axis=1)
    for dx in offsets:
        for dy in offsets:
            for dz in offsets:
                centre = centre0 + [dx, dy, dz]
                dvec = pattern3 - centre
                costs = _plane_costs(plane + local, dvec, centre, k0, d_cap)
                evaluations += len(local)
                i = int(np.argmin(costs))
                if not np.isfinite(costs[i]):
                    continue
                pts, mse = _model_and_register(plane + local[i], centre, pattern3, captured)
                if np.sum(mse) < best[0]:
                    best = (float(np.sum(mse)), pts, mse, centre, plane + local[i])
    return PaperModel(best[1], best[4], best[3], mse0, best[2], evaluations)
