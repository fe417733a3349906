"""Datasets, disparity file formats, synthetic scenes and augmentation for training and evaluation."""
