"""BVH motion capture parsing and forward kinematics, retargeting, the imitator node and DTW scoring."""
