name: 3d
