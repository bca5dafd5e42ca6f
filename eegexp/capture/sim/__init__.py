"""The simulated rig, the embedded default: a UR3-like robot, a Kinect V2-like camera, the fsaverage
head phantom with its EEG cap, and the simulated annotators."""
