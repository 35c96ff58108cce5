"""impep.calibration"""
