"""Synthetic GraspNet-layout datasets: objects, scenes, rendering and labels."""
