name: rgbd
channels: 4
