# Learner-aware attack: minimise the true return of the policy deployed on the victim's MaxEnt fit
# (advirl/attackers/learner_aware.py). It knows delta, learner=maxent and evaluator.deploy, and
# starts from the QCLP's answer; its answer depends on delta, so its points are blocks of one delta.
defaults:
  - /schema/attacker/learner_aware@_here_

norm: "2"          # 1, 2 or inf
solver: CLARABEL
method: auto       # how the QCLP start is solved (attacker=qclp's method)
temperatures: [0.5, 0.2, 0.1, 0.05, 0.02]  # greedy deployment smoothed by soft VI at these, in turn
steps: 4           # Frank-Wolfe steps per temperature, at most
line_search: 5     # step sizes 1, 1/2, ..., 2^-(line_search-1), each scored with the learner's own fit
starts: 6          # greedy: chords from the QCLP answer towards 6 random extreme points, before the steps
gap_tol: 1.0e-6    # a temperature ends once the Frank-Wolfe gap is below gap_tol * max(1, |J|)
