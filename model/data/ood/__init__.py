"""The out-of-domain validation set (issue 44, docs/ood_val.md): objects, backdrops and a renderer training never saw.

A 2 x 2 grid tells renderer shift from object shift: renderer {moderngl, the training renderer; Mitsuba 3} x objects
{data v2's training objects; held-out objects: YCB shapes, assimp's test models}. Every sequence's scene (object,
cameras, backdrop, light) is drawn once from the seed and its name and rendered by both renderers, so the two
renderer columns differ by the renderer alone. Backdrops come from sources training never used (Debian's wallpapers,
GIMP's patterns, OpenSimplex noise). Objects are split into a `select` half (written as the set lists' "val") and a
`report` half ("test"): choices are made on the first, figures reported on the second.

Files: sources.py (which objects, and what is kept out), images.py (backdrop and texture images), texturing.py
(textures for untextured meshes), labels.py (symmetry labels of held-out meshes), plan.py (sequences, halves,
cells), layout.py (the scene of one sequence), mitsuba_renderer.py, render.py (one sequence, both renderers),
cli.py (`aden render-ood`), card.py (the dataset card and the figures in docs/ood_val.md).
"""
