"""Full-block bundle adjustment with the navigation solution as a prior (issue 14): :mod:`~mmsba.block.prior`
(the smoother's error chain as sparse knot factors), :mod:`~mmsba.block.adjust` (the adjustment)."""
