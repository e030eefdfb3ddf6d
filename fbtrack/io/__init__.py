"""Readers and writers: video (timestamps), TOA5 and fan logs, CVAT/MOT annotations, results."""
