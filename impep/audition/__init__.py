"""impep.audition"""
