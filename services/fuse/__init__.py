"""The fuse service: every tile's detections as one set of robots (docs/tiles.md)."""
