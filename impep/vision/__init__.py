"""impep.vision"""
