name: d
channels: 1
