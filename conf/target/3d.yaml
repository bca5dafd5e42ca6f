name: 3d
dims: 3
