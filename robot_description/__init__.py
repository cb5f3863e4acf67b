"""The three-arm robot: parameters, URDF generation and kinematics (built in a later issue)."""
