arch: densenet121             # the grid's name for it (run folders)
name: densenet121        # any timm model name works
short: DN
