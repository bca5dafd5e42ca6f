name: 2d
dims: 2
