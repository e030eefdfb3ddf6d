"""The synthetic twin of a vertical-wind-tunnel firebrand experiment: physics, appearance,
rendering of the three videos, calibration boards, logs, annotations and ground truth."""
