"""The embedded default data: a procedural room rendered along a hand-held camera path (Replica layout)."""
