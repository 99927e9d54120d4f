"""Two-view geometry from local feature matches (issue 18): SIFT features, ratio-test matches, the essential
matrix of a pair, and how well a rotation hypothesis explains a pair's matches.

OpenCV does the detection, matching and robust fitting (a well-kept library; its MAGSAC++ essential-matrix
solver is the one the issue measured); this package fixes conventions: poses as in model/geometry.py (OpenCV
world-to-camera, the second view's camera coordinates X_b = R X_a + t), points in pixels of the full photo.
"""
