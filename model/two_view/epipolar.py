"""A pair's relative pose from its matches, and the Sampson error of a rotation hypothesis against them.

Points enter as normalised image coordinates (K^-1 [u, v, 1]); a pose (R, t) maps the first view's camera
coordinates to the second's, X_b = R X_a + t, so the essential matrix is E = [t]x R and x_b^T E x_a = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from model.two_view.features import ImageFeatures
from model.two_view.matching import ratio_matches

MIN_MATCHES = 12  # fewer: no essential matrix is fitted
MIN_INLIERS = 15  # fewer inliers: the pair is not trusted (its geometric term stays flat)
THRESHOLD_PX = 1.5  # MAGSAC's inlier threshold, pixels
# A pair whose matches a homography explains about as well as the essential matrix (homography inliers / essential
# inliers at least this) is not trusted: its motion is a plane's or a backdrop's (a panned photo, a far wall, a
# rotation in place), not the object's. COLMAP's two-view rule, with its ratio chosen on data v2's val split
# (docs/geometry.md: the pairs a homography explains are almost all wrong).
MAX_HOMOGRAPHY_RATIO = 0.95
HOMOGRAPHY_THRESHOLD_PX = 3.0
# A hypothesis is scored on at most this many of a pair's inliers, evenly spread, their sum scaled to the count: every
# hypothesis of the set is scored on every trusted pair, which cost ~40 ms a pair of 329 inliers for 501 hypotheses
# (the motorcycle stereo pair at 320 px), and beyond a hundred or so matches the likelihood's shape barely changes.
MAX_SCORED_MATCHES = 128


@dataclass(frozen=True)
class PairGeometry:
    """What two photos' matches say: the normalised coordinates of the essential matrix's inliers in each view
    (I, 3), the essential matrix's pose (R, unit t; None when it could not be fitted or too few inliers support
    it) and the inlier count."""

    rays_a: np.ndarray
    rays_b: np.ndarray
    rotation: np.ndarray | None
    translation: np.ndarray | None
    inliers: int
    focal: float = 1.0  # pixels (the two photos' mean): turns pixel thresholds into normalised ones
    homography_ratio: float = 0.0  # homography inliers / essential inliers (MAX_HOMOGRAPHY_RATIO)

    @property
    def trusted(self) -> bool:
        return self.rotation is not None


def normalised(points: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """(M, 2) pixels -> (M, 3) homogeneous normalised image coordinates."""
    homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    return homogeneous @ np.linalg.inv(intrinsics).T


def pair_geometry(
    a: ImageFeatures,
    b: ImageFeatures,
    threshold_px: float = THRESHOLD_PX,
    min_inliers: int = MIN_INLIERS,
    max_homography_ratio: float = MAX_HOMOGRAPHY_RATIO,
) -> PairGeometry:
    """Matches a to b and fits the essential matrix (MAGSAC++), then the pose it implies (cheirality); trusted when
    at least `min_inliers` matches support it and a homography does not explain them about as well."""
    focal = 0.5 * (a.intrinsics[0, 0] + b.intrinsics[0, 0])
    empty = PairGeometry(np.zeros((0, 3)), np.zeros((0, 3)), None, None, 0, focal)
    pairs = ratio_matches(a, b)
    if len(pairs) < MIN_MATCHES:
        return empty
    xa = normalised(a.points[pairs[:, 0]], a.intrinsics)
    xb = normalised(b.points[pairs[:, 1]], b.intrinsics)
    essential, mask = cv2.findEssentialMat(
        xa[:, :2], xb[:, :2], np.eye(3), method=cv2.USAC_MAGSAC, prob=0.9999, threshold=threshold_px / focal
    )
    if essential is None or essential.shape != (3, 3):
        return empty
    count, rotation, translation, pose_mask = cv2.recoverPose(essential, xa[:, :2], xb[:, :2], np.eye(3), mask=mask)
    keep = pose_mask.ravel() > 0
    if count < min_inliers:
        return PairGeometry(xa[keep], xb[keep], None, None, int(count), focal)
    ratio = homography_inliers(a.points[pairs[:, 0]], b.points[pairs[:, 1]]) / count
    if ratio >= max_homography_ratio:
        return PairGeometry(xa[keep], xb[keep], None, None, int(count), focal, ratio)
    unit_t = translation.ravel() / np.linalg.norm(translation)
    return PairGeometry(xa[keep], xb[keep], rotation, unit_t, int(count), focal, ratio)


def homography_inliers(points_a: np.ndarray, points_b: np.ndarray) -> int:
    """How many of the matches (pixels, (M, 2) each) one homography explains within HOMOGRAPHY_THRESHOLD_PX."""
    _, mask = cv2.findHomography(points_a, points_b, cv2.RANSAC, HOMOGRAPHY_THRESHOLD_PX)
    return 0 if mask is None else int(mask.sum())


def best_translations(rotations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray) -> np.ndarray:
    """(H, 3, 3) rotations -> (H, 3) unit translations minimising the algebraic epipolar error
    sum_m (t . ((R x_a) x x_b))^2, the smallest eigenvector of each hypothesis's 3x3 scatter matrix."""
    return _best_translations(_rotated(rotations, rays_a), rays_b)


def _rotated(rotations: np.ndarray, rays_a: np.ndarray) -> np.ndarray:
    """(H, M, 3): R x_a for every hypothesis and match (matmul, not einsum: several times faster at H = 501)."""
    return rays_a @ rotations.transpose(0, 2, 1)


def _best_translations(rotated: np.ndarray, rays_b: np.ndarray) -> np.ndarray:
    rows = np.cross(rotated, rays_b)  # (H, M, 3): x_b^T [t]x R x_a = t . ((R x_a) x x_b)
    _, vectors = np.linalg.eigh(rows.transpose(0, 2, 1) @ rows)
    return vectors[:, :, 0]


def signed_sampson(rotations: np.ndarray, translations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray):
    """(H, M) signed Sampson distances (normalised-coordinate units) of the M matches under E = [t]x R."""
    tx = np.zeros((len(translations), 3, 3))
    tx[:, 0, 1], tx[:, 0, 2], tx[:, 1, 2] = -translations[:, 2], translations[:, 1], -translations[:, 0]
    tx[:, 1, 0], tx[:, 2, 0], tx[:, 2, 1] = translations[:, 2], -translations[:, 1], translations[:, 0]
    essential = tx @ rotations
    ex_a = rays_a @ essential.transpose(0, 2, 1)  # (H, M, 3): E x_a
    etx_b = rays_b @ essential  # E^T x_b
    residual = (ex_a * rays_b).sum(-1)
    denominator = ex_a[..., 0] ** 2 + ex_a[..., 1] ** 2 + etx_b[..., 0] ** 2 + etx_b[..., 1] ** 2
    return residual / np.sqrt(np.maximum(denominator, 1e-18))


def sampson_errors(rotations: np.ndarray, translations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray):
    """(H, M) squared Sampson distances (normalised-coordinate units) of the M matches under E = [t]x R."""
    return signed_sampson(rotations, translations, rays_a, rays_b) ** 2


def hypothesis_errors(rotations: np.ndarray, pair: PairGeometry) -> np.ndarray:
    """(H, M) squared Sampson distances of the pair's inlier matches under each rotation, its translation the
    best for it (`best_translations`)."""
    translations = best_translations(rotations, pair.rays_a, pair.rays_b)
    return sampson_errors(rotations, translations, pair.rays_a, pair.rays_b)


def behind_cameras(
    rotated: np.ndarray, translations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray, min_parallax: float
) -> np.ndarray:
    """(H, M) bool: the match triangulates behind one of the two cameras under (R, t) (`rotated`: R x_a, (H, M, 3)),
    t's sign the one that puts more of the matches in front (the smallest eigenvector has none of its own). Depths
    z_a, z_b are the least squares solution of z_b x_b = z_a R x_a + t. Matches whose rays meet at under
    `min_parallax` radians are never counted: there, noise alone picks the sign of the depths."""
    a = (rays_a * rays_a).sum(-1)  # |R x_a|^2 = |x_a|^2
    b = (rays_b * rays_b).sum(-1)
    c = (rotated * rays_b).sum(-1)  # (H, M): (R x_a) . x_b
    p = -(rotated * translations[:, None]).sum(-1)  # -(R x_a) . t
    q = translations @ rays_b.T  # x_b . t
    det = a * b - c**2  # |x_a|^2 |x_b|^2 sin^2(the rays' angle)
    parallax = det > (np.sin(min_parallax) ** 2) * a * b
    safe = np.where(parallax, det, 1.0)
    z_a, z_b = (b * p + c * q) / safe, (c * p + a * q) / safe
    behind = parallax & ((z_a <= 0) | (z_b <= 0))
    flipped = parallax & ((z_a >= 0) | (z_b >= 0))  # with -t both depths change sign
    use_flip = flipped.sum(1) < behind.sum(1)
    return np.where(use_flip[:, None], flipped, behind)


def rotation_log_likelihood(rotations: np.ndarray, pair: PairGeometry, sigma: float, cap: float = 9.0):
    """(H,) how well each rotation hypothesis explains the pair's inlier matches, translation chosen per
    hypothesis: -(1/2) sum_m min(sampson_m / sigma^2, cap), a truncated Gaussian log-likelihood (the cap keeps
    one mismatch from vetoing a hypothesis), where a match the hypothesis puts behind a camera counts as the cap:
    a rotation far from the truth can pass its epipolar lines near few, clustered matches, but not in front of
    both cameras (the cheirality test that picks the essential matrix's pose, cv2.recoverPose). `sigma` is in
    normalised units (pixels / focal); parallax under 2 sigma is not tested. At most MAX_SCORED_MATCHES matches
    are scored. Zeros when the pair is not trusted: then the geometric term is flat and leaves a ranking
    unchanged."""
    if not pair.trusted:
        return np.zeros(len(rotations))
    rays_a, rays_b = pair.rays_a, pair.rays_b
    if len(rays_a) > MAX_SCORED_MATCHES:  # evenly spread over the inliers; their sum stands for all of them
        keep = np.linspace(0, len(rays_a) - 1, MAX_SCORED_MATCHES).round().astype(np.int64)
        rays_a, rays_b = rays_a[keep], rays_b[keep]
    rotated = _rotated(rotations, rays_a)  # shared by the translations and the cheirality test
    translations = _best_translations(rotated, rays_b)
    terms = np.minimum(sampson_errors(rotations, translations, rays_a, rays_b) / sigma**2, cap)
    terms[behind_cameras(rotated, translations, rays_a, rays_b, 2 * sigma)] = cap
    return -0.5 * terms.sum(axis=1) * (len(pair.rays_a) / len(rays_a))


def supporting_matches(rotation: np.ndarray, pair: PairGeometry, threshold_px: float = 2 * THRESHOLD_PX) -> int:
    """How many of the pair's inlier matches a rotation explains within `threshold_px` (Sampson distance, its
    best translation): what the answer reports as the geometric support of a top hypothesis."""
    if not pair.trusted:
        return 0
    return int((hypothesis_errors(rotation[None], pair)[0] < (threshold_px / pair.focal) ** 2).sum())
