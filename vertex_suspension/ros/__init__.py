"""ros layer of vertex_suspension (see docs/architecture.md)."""
