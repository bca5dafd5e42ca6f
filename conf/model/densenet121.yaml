name: densenet121
short: DN
pretrained_file: null      # local ImageNet weights; none -> random init with a warning
