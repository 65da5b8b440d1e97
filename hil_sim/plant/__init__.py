"""The fish plant: crank-slider kinematics, the paper's elastic tail, the planar swimmer with both servos
compiled, calibration against the paper, and the metrics taken from ground truth."""
