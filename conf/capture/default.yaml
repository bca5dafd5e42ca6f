# Pose planning and recording (paper 2.1): the settings and their defaults (the paper's workspace box and
# sessions, stop-and-go) are declared in eegexp/capture/settings.py; an experiment, a file here or the
# command line chooses other values (capture.sessions.train.n_frames=..., capture.order=short_path).
# The simulated rig films these sessions; a real rig's safety envelope is rig.limits (conf/rig/).
{}
