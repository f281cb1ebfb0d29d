"""Host side of the P3-DX wire: the ARIA/SIP codec, links, the robot client and the odometry filter."""
