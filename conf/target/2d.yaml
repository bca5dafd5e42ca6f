name: 2d
