"""A pair's relative pose from its matches, and the Sampson error of a rotation hypothesis against them.

Points enter as normalised image coordinates (K^-1 [u, v, 1]); a pose (R, t) maps the first view's camera
coordinates to the second's, X_b = R X_a + t, so the essential matrix is E = [t]x R and x_b^T E x_a = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from model.two_view.features import ImageFeatures
from model.two_view.matching import ratio_matches
from model.two_view.settings import MIN_INLIERS

MIN_MATCHES = 12  # fewer: no essential matrix is fitted
THRESHOLD_PX = 1.5  # MAGSAC's inlier threshold, pixels
# A pair whose matches a homography explains about as well as the essential matrix (homography inliers / essential
# inliers at least this) is not trusted: its motion is a plane's or a backdrop's (a panned photo, a far wall, a
# rotation in place), not the object's. COLMAP's two-view rule, with its ratio chosen on data v2's val split
# (docs/geometry.md: the pairs a homography explains are almost all wrong).
MAX_HOMOGRAPHY_RATIO = 0.95
HOMOGRAPHY_THRESHOLD_PX = 3.0
# A hypothesis is scored on at most this many of a pair's inliers, evenly spread, their sum scaled to the count: every
# hypothesis of the set is scored on every trusted pair (~6 ms a pair for 502 hypotheses at 64, one core), and
# beyond a few dozen matches spread over the photo the likelihood's shape barely changes (tests/test_two_view.py).
MAX_SCORED_MATCHES = 64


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

    def inverted(self) -> PairGeometry:
        """The same pair seen from b to a (X_a = R^T X_b - R^T t)."""
        if self.rotation is None or self.translation is None:
            return replace(self, rays_a=self.rays_b, rays_b=self.rays_a)
        r_t = self.rotation.T
        return replace(self, rays_a=self.rays_b, rays_b=self.rays_a, rotation=r_t, translation=-r_t @ self.translation)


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
    return _epipolar(rotations, rays_a, rays_b).translations


def signed_sampson(rotations: np.ndarray, translations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray):
    """(H, M) signed Sampson distances (normalised-coordinate units) of the M matches under E = [t]x R."""
    return _epipolar(rotations, rays_a, rays_b, translations).signed_sampson()


def best_signed_sampson(rotations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray) -> np.ndarray:
    """(H, M) signed Sampson distances of the matches under each rotation and its best translation, in one pass."""
    return _epipolar(rotations, rays_a, rays_b).signed_sampson()


def sampson_errors(rotations: np.ndarray, translations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray):
    """(H, M) squared Sampson distances (normalised-coordinate units) of the M matches under E = [t]x R."""
    return signed_sampson(rotations, translations, rays_a, rays_b) ** 2


def hypothesis_errors(rotations: np.ndarray, pair: PairGeometry) -> np.ndarray:
    """(H, M) squared Sampson distances of the pair's inlier matches under each rotation, its translation the
    best for it (`best_translations`)."""
    return best_signed_sampson(rotations, pair.rays_a, pair.rays_b) ** 2


@dataclass(frozen=True)
class _Epipolar:
    """The epipolar quantities of H hypotheses and M matches, each coordinate an (H, M) array: R x_a's coordinates,
    the residual x_b^T E x_a, the Sampson denominator, and the (H, 3) unit translations used."""

    rotated: tuple[np.ndarray, np.ndarray, np.ndarray]
    residual: np.ndarray
    denominator: np.ndarray
    translations: np.ndarray

    def signed_sampson(self) -> np.ndarray:
        return self.residual / np.sqrt(np.maximum(self.denominator, 1e-18))

    def sampson(self) -> np.ndarray:
        return self.residual**2 / np.maximum(self.denominator, 1e-18)


def _epipolar(rotations: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray, translations=None) -> _Epipolar:
    """A coordinate at a time on (H, M) arrays: no (H, M, 3) temporaries, batched 3x3 products or np.cross, which
    cost several times more in numpy at these sizes. `translations` (H, 3) unit, or None for each rotation's best
    (the smallest eigenvector of the scatter of the residual's rows)."""
    h, m = len(rotations), len(rays_a)
    r0, r1, r2 = (rotations.reshape(3 * h, 3) @ rays_a.T).reshape(h, 3, m).transpose(1, 0, 2)  # R x_a, (H, M) each
    b0, b1, b2 = rays_b.T
    c0, c1, c2 = r1 * b2 - r2 * b1, r2 * b0 - r0 * b2, r0 * b1 - r1 * b0  # (R x_a) x x_b: its t . is the residual
    if translations is None:
        rows = np.stack([c0, c1, c2], axis=1)  # (H, 3, M)
        translations = np.linalg.eigh(rows @ rows.transpose(0, 2, 1))[1][:, :, 0]
    t0, t1, t2 = translations[:, 0:1], translations[:, 1:2], translations[:, 2:3]
    residual = t0 * c0 + t1 * c1 + t2 * c2  # x_b^T E x_a with E = [t]x R
    ex0, ex1 = t1 * r2 - t2 * r1, t2 * r0 - t0 * r2  # E x_a = t x (R x_a), its first two coordinates
    v0, v1, v2 = b1 * t2 - b2 * t1, b2 * t0 - b0 * t2, b0 * t1 - b1 * t0  # E^T x_b = R^T (x_b x t)
    ey0 = rotations[:, 0, 0:1] * v0 + rotations[:, 1, 0:1] * v1 + rotations[:, 2, 0:1] * v2
    ey1 = rotations[:, 0, 1:2] * v0 + rotations[:, 1, 1:2] * v1 + rotations[:, 2, 1:2] * v2
    return _Epipolar((r0, r1, r2), residual, ex0**2 + ex1**2 + ey0**2 + ey1**2, translations)


def behind_cameras(
    along: np.ndarray,
    depth_a: np.ndarray,
    depth_b: np.ndarray,
    norms_a: np.ndarray,
    norms_b: np.ndarray,
    min_parallax: float,
    either_sign: bool = True,
) -> np.ndarray:
    """(H, M) bool: the match triangulates behind one of the two cameras under (R, t), from the dot products
    along = (R x_a) . x_b, depth_a = -(R x_a) . t, depth_b = x_b . t (H, M) and |x_a|^2, |x_b|^2 (M,). Depths z_a, z_b
    are the least squares solution of z_b x_b = z_a R x_a + t. With `either_sign`, t's sign is the one that puts
    more of the matches in front (the smallest eigenvector has none of its own). Matches whose rays meet at under
    `min_parallax` radians are never counted: there, noise alone picks the sign of the depths."""
    det = norms_a * norms_b - along**2  # |x_a|^2 |x_b|^2 sin^2(the rays' angle)
    parallax = det > (np.sin(min_parallax) ** 2) * norms_a * norms_b
    safe = np.where(parallax, det, 1.0)
    z_a, z_b = (norms_b * depth_a + along * depth_b) / safe, (along * depth_a + norms_a * depth_b) / safe
    behind = parallax & ((z_a <= 0) | (z_b <= 0))
    if not either_sign:
        return behind
    flipped = parallax & ((z_a >= 0) | (z_b >= 0))  # with -t both depths change sign
    use_flip = flipped.sum(1) < behind.sum(1)
    return np.where(use_flip[:, None], flipped, behind)


def rotation_log_likelihood(
    rotations: np.ndarray, pair: PairGeometry, sigma: float, cap: float = 9.0, translations: np.ndarray | None = None
):
    """(H,) how well each rotation hypothesis explains the pair's inlier matches: -(1/2) sum_m min(sampson_m /
    sigma^2, cap), a truncated Gaussian log-likelihood (the cap keeps one mismatch from vetoing a hypothesis), where
    a match the hypothesis puts behind a camera counts as the cap: a rotation far from the truth can pass its
    epipolar lines near few, clustered matches, but not in front of both cameras (the cheirality test that picks the
    essential matrix's pose, cv2.recoverPose). The translation is each rotation's best (`best_translations`), or
    the given (H, 3) ones (their length ignored, their sign kept). `sigma` is in normalised units (pixels / focal);
    parallax under 2 sigma is not tested. At most MAX_SCORED_MATCHES matches are scored. Zeros when the pair is not
    trusted: then the geometric term is flat and leaves a ranking unchanged.

    The same values as sampson_errors and a match-by-match cheirality test (tests/test_two_view.py compares them),
    computed a coordinate at a time on (H, M) arrays, in blocks of hypotheses: 502 hypotheses on 64 matches take
    ~6 ms, where the (H, M, 3) form with batched 3x3 products and np.cross took ~15 ms on 128 (one core)."""
    if not pair.trusted:
        return np.zeros(len(rotations))
    rays_a, rays_b = pair.rays_a, pair.rays_b
    if len(rays_a) > MAX_SCORED_MATCHES:  # evenly spread over the inliers; their sum stands for all of them
        keep = np.linspace(0, len(rays_a) - 1, MAX_SCORED_MATCHES).round().astype(np.int64)
        rays_a, rays_b = rays_a[keep], rays_b[keep]
    given = translations is not None
    if given:
        translations = translations / np.maximum(np.linalg.norm(translations, axis=-1, keepdims=True), 1e-12)
    norms_a, norms_b = (rays_a * rays_a).sum(-1), (rays_b * rays_b).sum(-1)
    total = np.empty(len(rotations))
    size = max(1, _BLOCK_ELEMENTS // len(rays_a))
    for start in range(0, len(rotations), size):
        block = slice(start, start + size)
        given_t = translations[block] if given else None
        total[block] = _block_terms(rotations[block], given_t, rays_a, rays_b, norms_a, norms_b, sigma, cap).sum(1)
    return -0.5 * total * (len(pair.rays_a) / len(rays_a))


# Hypotheses scored a block at a time, ~8k (hypothesis, match) elements a block: its float64 temporaries (64 KB) stay
# in cache, where at H = 502 whole each is 0.25-0.5 MB, allocated and faulted in afresh (9.1 against 6.1 ms on 64
# matches), and blocks much smaller pay numpy's cost per call ~40 times a block (9.9 ms at 2k elements).
_BLOCK_ELEMENTS = 8192


def _block_terms(rotations, translations, rays_a, rays_b, norms_a, norms_b, sigma: float, cap: float) -> np.ndarray:
    """(H, M) the truncated, cheirality-checked terms of rotation_log_likelihood for a block of hypotheses."""
    e = _epipolar(rotations, rays_a, rays_b, translations)
    terms = np.minimum(e.sampson() / sigma**2, cap)
    (r0, r1, r2), (b0, b1, b2), t = e.rotated, rays_b.T, e.translations
    t0, t1, t2 = t[:, 0:1], t[:, 1:2], t[:, 2:3]
    along = r0 * b0 + r1 * b1 + r2 * b2
    depth_a, depth_b = -(r0 * t0 + r1 * t1 + r2 * t2), b0 * t0 + b1 * t1 + b2 * t2
    either_sign = translations is None  # a translation of its own has no sign; a given one has
    terms[behind_cameras(along, depth_a, depth_b, norms_a, norms_b, 2 * sigma, either_sign)] = cap
    return terms


def supporting_matches(rotation: np.ndarray, pair: PairGeometry, threshold_px: float = 2 * THRESHOLD_PX) -> int:
    """How many of the pair's inlier matches a rotation explains within `threshold_px` (Sampson distance, its
    best translation): what the answer reports as the geometric support of a top hypothesis."""
    if not pair.trusted:
        return 0
    return int((hypothesis_errors(rotation[None], pair)[0] < (threshold_px / pair.focal) ** 2).sum())
