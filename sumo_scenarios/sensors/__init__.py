"""Pseudo-sensors: a trimesh/Embree-cast town scene, four cameras, a LiDAR and their labels."""
