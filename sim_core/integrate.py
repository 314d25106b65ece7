"""The one integration rule every mechanical state of the model uses."""

from .kernel import kernel_function


@kernel_function
def step_nonnegative(x0, rate, dt_s):
    """Explicit Euler step x1 = x0 + rate*dt for a quantity that cannot go below zero.

    A speed that would cross zero stops at zero (brakes or friction hold it): the rate
    actually applied, -x0/dt, is returned so callers can book the holding work.
    """
    x1 = x0 + rate * dt_s
    if x1 < 0.0:
        return 0.0, -x0 / dt_s
    return x1, rate
