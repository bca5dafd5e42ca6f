# Label transfer (paper 2.2) and the simulated annotators.
visible_max_distance_mm: 5.0
annotation_noise_px: 1.0   # simulated reference clicks
manual_noise_px: 0.5       # simulated manual test labels
