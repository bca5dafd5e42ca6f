"""Capture (paper 2.1): the poses to visit (:mod:`.planning`), driving a rig through them and the
session's journal (:mod:`.acquisition`), the rig backends (:mod:`.rig`: UR robot, RGB-D cameras,
replay) and the simulated rig (:mod:`.sim`)."""
