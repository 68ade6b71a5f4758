"""Plants the controller can fly.

:mod:`.sim` is the nonlinear simulated Flying Platform (6-DOF rigid body, fan
and flap lags, physical saturation, repeatable disturbances, seeded noise).
"""
