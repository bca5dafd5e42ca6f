"""From a session's frames to a subject's montage: each frame's predicted electrodes registered into one
frame from the frames' depth and colour (:mod:`.register`), fused with their uncertainty (:mod:`.fuse`),
and put in the head frame of the fiducials (:func:`.montage.localize`); the network's per-frame points
(:mod:`.predictions`); the settings (:mod:`.settings`, the schema's ``localize.method``). The algorithms
take data: the stage app ``eegexp localize`` reads and writes. Nothing is imported here, so the schema
reads the settings without the algorithms' imports."""
