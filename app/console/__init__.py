"""The operator console (viser): 3D scene, C-space heatmap, plan/approve/execute."""
