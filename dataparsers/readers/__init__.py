"""One reader per dataset layout; each returns a `FrameStream`."""
