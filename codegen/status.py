"""Status flags (bit mask) shared by every generated solver; the generated C defines the
same values with the problem's prefix."""

OK = 0
NONFINITE_INPUT = 1
DIVERGED = 2
CLIPPED = 4              # C/GMRES: the barrier safeguard clipped a step
BAD_TIME = 8
NOT_INITIALIZED = 16
NO_REFERENCE = 32
BAD_ARGUMENT = 64
RECOVERED = 128
FALLBACK = 256
CONTRACTION_RELAXED = 512  # mDMPC: a contraction constraint had no solution inside the bounds
LAW_SATURATED = 1024       # BSC: the auxiliary law exceeded the force bound and was saturated

STATUS_NAMES = {NONFINITE_INPUT: "nonfinite_input", DIVERGED: "diverged",
                CLIPPED: "barrier_clipped", BAD_TIME: "bad_time",
                NOT_INITIALIZED: "not_initialized", NO_REFERENCE: "no_reference",
                BAD_ARGUMENT: "bad_argument", RECOVERED: "recovered", FALLBACK: "fallback",
                CONTRACTION_RELAXED: "contraction_relaxed", LAW_SATURATED: "law_saturated"}
