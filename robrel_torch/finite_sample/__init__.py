"""finite_sample"""
