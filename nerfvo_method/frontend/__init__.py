"""The streaming front end inside `ns-train`: the tracking process, the relay to the dense stage and the keyframe store, and the run's keyframe files."""
