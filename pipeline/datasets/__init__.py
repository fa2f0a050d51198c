"""Dataset layouts (KITTI odometry, Malaga 2013), download/import, and the synthetic world."""
