"""Geometry over many frames (issue 30): the pairs worth matching, each pair's relative pose, and one rotation per
frame averaged over all the trusted pairs, for a unary request's photos and for a capture session's stream."""
