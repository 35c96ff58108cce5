"""impep.bvm"""
