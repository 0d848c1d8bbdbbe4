"""Evaluation: MotionNet's protocol on bags with ground truth, its pictures and the training curve."""
