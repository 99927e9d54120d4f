"""How strongly the matches guide the ranking (no OpenCV import: the CLI and the service read these)."""

from __future__ import annotations

from dataclasses import dataclass

# The log-probability bonus per unit of log-likelihood (the logit gains the checkpoint's temperature times it:
# model/two_view/guidance.py); `aden evaluate --geometry on --geometry-weight W` on the validation
# split is how it is chosen.
DEFAULT_WEIGHT = 0.01  # with the model's ranking and veto below, the best on data v2's val split (docs/geometry.md)
DEFAULT_SIGMA_PX = 2.0  # the matches' noise, pixels
GEOMETRY_MODES = ("off", "on", "only")  # the model alone, model + matches, matches alone
GUIDED_RANKINGS = ("discriminator", "model")  # GeometrySettings.ranking
MIN_INLIERS = 15  # fewer inliers: a pair is not trusted (its geometric term stays flat)
# The features' bounds, served and evaluated alike (model/two_view/features.py's defaults): the long side SIFT sees
# and the features it keeps. OpenCV's SIFT doubles its input before the first octave, so its cost grows with the
# pixels, its descriptors' with the features, and brute-force matching with their square: at 224 px and 384 features
# a 640x480 photo costs ~30 ms and a pair ~7 ms, against ~63 and ~17 ms at 320 px and 1,024 (one core, measured on
# the motorcycle stereo pair, which still gives a rotation within 0.5 degrees of the identity; docs/performance.md
# has the served cost). Data v2's frames (224 x 168, a median of ~65 features, few over 384) are seen whole.
FEATURE_MAX_SIDE = 224
MAX_FEATURES = 384
# The features of a capture session's frames and of the unary request's every-pair geometry (model/multiview):
# the matcher's own resolution, many features and a low contrast threshold. On data v2's dense walk-arounds (320 px)
# OpenCV's default threshold 0.04 kept a median of 54 keypoints a frame, 0.01 kept 260, and poselib's right
# relative poses at 0-15 degree gaps rose from 65 % to 76 %; on the three hardest objects (a black book, a yellow
# book, a wooden shelf) 0.005 kept 350-550 keypoints a frame and more of their adjacent pairs right than 0.01
# (docs/capture.md has the whole split at 0.005).
SESSION_FEATURE_MAX_SIDE = 640
SESSION_MAX_FEATURES = 2000
SESSION_CONTRAST_THRESHOLD = 0.005


@dataclass(frozen=True)
class GeometrySettings:
    weight: float = DEFAULT_WEIGHT
    sigma_px: float = DEFAULT_SIGMA_PX
    translation: str = "best"  # "best": each rotation's best-fitting translation; "hypothesis": the one it implies
    refine: bool = True  # the top hypothesis refined on the matches (model/two_view/refine.py)
    # What orders a guided photo's hypotheses: "discriminator", its guided logits (argmax); "model", the predictor's
    # own ranking (MM for the shipped model) over them, its weights the guided softmax.
    ranking: str = "model"
    # The model's veto: a photo's matches guide it only where the model's own belief (the tempered softmax) puts at
    # least this mass within model_radius_deg of the matches' rotation; elsewhere its answer is the model's alone.
    # Matches on a background that does not move with the object (a panned photo, a turntable) are trusted by
    # their inliers and wrong; a trained model does not believe them. 0: no veto. Served: none, the relative veto
    # below instead (an absolute mass of 0.5 would veto the real stereo pair's right matches, where the shipped
    # model, out of its domain, puts 0.32 of its belief within 30 degrees of them: tests/service/test_geometry.py).
    min_model_mass: float = 0.0
    model_radius_deg: float = 30.0
    # The relative veto: that mass at least this share of the most the model puts within model_radius_deg of any
    # of its own hypotheses (its densest region). A flat belief (photos out of the model's domain) then vetoes
    # little (the shipped model keeps the real stereo pair's matches: 0.75 of its densest); one sure of another
    # answer vetoes. 0: none.
    min_model_ratio: float = 0.25  # the best of the sweep on data v2's val split (docs/geometry.md)
