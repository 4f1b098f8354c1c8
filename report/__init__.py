"""`linetracer-report`: the paper's line-tracer findings (sections 4.1-4.2, 4.5), regenerated and measured.

The top of the layering: it reads datasets (collect), trains and evaluates (train), and runs the models
(model); nothing imports it.
"""
