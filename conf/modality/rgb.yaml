name: rgb
channels: 3
