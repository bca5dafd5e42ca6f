# A 32-channel cap as EEG labs use it: BioSemi's 32-electrode layout of the 10-10
# system, placed by MNE's fsaverage 10-05 montage (its 10-10 montage lacks AF3, AF4, PO3, PO4).
# No frame shows all of it: the reference needs an electrode per frame (labels.reference_mode:
# per_electrode).
name: biosemi32
montage: fsaverage_1005
electrodes: [Fp1, AF3, F7, F3, FC1, FC5, T7, C3, CP1, CP5, P7, P3, Pz, PO3, O1, Oz,
             O2, PO4, P4, P8, CP6, CP2, C4, T8, FC6, FC2, F4, F8, AF4, Fp2, Fz, Cz]
electrode_radius_mm: 6.0
electrode_height_mm: 3.0
cap_margin_mm: 15.0
