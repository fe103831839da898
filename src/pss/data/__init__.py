"""Datasets (DPPO npz layout, robomimic HDF5), normalization statistics, scripted demos."""
