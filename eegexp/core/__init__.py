"""What every section uses: rigid transforms and rotations (:mod:`.geometry`), camera models and
projection (:mod:`.camera`), the paper's metrics (:mod:`.metrics`), the project's errors
(:mod:`.errors`) and atomic file writes (:mod:`.io`, for the artifact readers and writers only)."""
