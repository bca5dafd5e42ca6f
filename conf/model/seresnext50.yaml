name: seresnext50_32x4d
short: SR
pretrained_file: null
