name: rgbd
