"""Status codes returned by the jitted kernels; the Python edge turns them into results or errors."""

STEADY = 0          # steady state detected (Fig. 10 indicator below tol_convergence)
DONE = 1            # swept: the reference reached amplitude_stop / fixed number of periods done
NOT_CONVERGED = 2   # the period budget ran out before steady state
NON_FINITE = 3      # the plant state became NaN or infinite
RUNAWAY = 4         # |x| exceeded the runaway limit
LOCK_LOST = 5       # phase-locked loop: the frequency left its bounds

MESSAGES = {
    STEADY: "steady state reached",
    DONE: "segment complete",
    NOT_CONVERGED: "no steady state within the period budget",
    NON_FINITE: "plant state became non-finite",
    RUNAWAY: "response exceeded the runaway limit",
    LOCK_LOST: "the phase-locked loop lost its lock (the frequency left its bounds)",
}

DIVERGED = (NON_FINITE, RUNAWAY)
