arch: seresnext50             # the grid's name for it (run folders)
name: seresnext50_32x4d  # timm's SE-ResNeXt50
short: SR
