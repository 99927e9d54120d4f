"""The paper's evaluation: pairwise rotation accuracy and camera-centre accuracy (protocol.md)."""
