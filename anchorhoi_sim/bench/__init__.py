"""Tracking benchmark: scripted scenarios with ground truth, synthetic detections, baselines, tables."""
