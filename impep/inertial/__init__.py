"""impep.inertial"""
