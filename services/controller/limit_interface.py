"""The one interface of the controller's safety limits, and how the limits of one stage combine.

A limit is a :class:`Limit`: :meth:`Limit.inequalities` gives, for this control period, linear
inequalities on the variable x of one stage of the controller,

    lb <= x <= ub   (a box)   and   G x <= h   (rows),

read from one shared :class:`LimitContext`. The stages (``Limit.stage``) and their variables:

- ``QP_ACCELERATION``: QP 24a, x = qdd. Boxes only (the QP keeps its box-only active-set shortcut).
  Their intersection also bounds the robot's acceleration after the QPs: the command a of eq. 4 plus
  what the operator's push adds, lb <= a + a_ext <= ub (the joint-limit layer of the torque law).
- ``QP_WRENCH``: QP 24b, x = f. Boxes and rows; the QP with the rows is solved only in the periods
  where some limit gives rows (the box-only one otherwise).
- ``COMMAND``: after the QPs, x = the commanded acceleration a of eq. 4, already within the box above.
  Rows only, at most one in all: it is met by an exact projection onto the box and the row, and with
  the torque limits by a small QP.

The controller keeps one list of limits (``QPController.limits``) and one :class:`LimitSet` per stage,
which intersects the boxes and stacks the rows. A new safety limit is one new subclass, added with
``QPController.add_limit``. This is the pattern of Pink's ``Limit.compute_qp_inequalities``, on the
variables of QP 24.
"""

from __future__ import annotations

import abc

import numpy as np

QP_ACCELERATION = "QP 24a: joint accelerations"
QP_WRENCH = "QP 24b: wrench"
COMMAND = "command of eq. 4"


class LimitContext:
    """What the limits read in one control period, kept up to date by the controller.

    ``model``: the :class:`~services.controller.model.RobotModel` at this period's state (R, J, Jdqd,
    xdot); ``qdq``: the measured state [q; dq] (2 x n, with the views ``q`` and ``dq``);
    ``contact_normal_sign``: the pressing direction (+-1) along the tool's z while in contact, else 0
    (set once QP 24b's tasks found it); ``a``, ``a_ext``: the commanded acceleration of eq. 4 (within
    the box of QP 24a) and what the operator's push adds, read by COMMAND limits only."""

    __slots__ = ("model", "qdq", "q", "dq", "contact_normal_sign", "a", "a_ext")

    def __init__(self, model, qdq: np.ndarray, a: np.ndarray, a_ext: np.ndarray):
        self.model = model
        self.qdq = qdq
        self.q, self.dq = qdq[0], qdq[1]
        self.contact_normal_sign = 0.0
        self.a, self.a_ext = a, a_ext


class Inequalities:
    """lb <= x <= ub (both None: no box) and G x <= h (both None: no rows), in arrays the limit owns and
    fills in place. ``unchanged``: the box holds the same values as at the limit's previous call (the
    QP's caches of its bounds then stay valid)."""

    __slots__ = ("lb", "ub", "G", "h", "unchanged")

    def __init__(self, lb=None, ub=None, G=None, h=None):
        self.lb, self.ub, self.G, self.h = lb, ub, G, h
        self.unchanged = False


class Limit(abc.ABC):
    """A safety limit: linear inequalities on the variable of one stage (see the module docstring).

    ``has_box``: it gives a box every period; ``n_rows``: the number of rows it gives when it acts
    (fixed, as the QPs are set up once)."""

    stage: str = QP_ACCELERATION
    has_box: bool = True
    n_rows: int = 0

    @abc.abstractmethod
    def inequalities(self, ctx: LimitContext) -> Inequalities | None:
        """This period's inequalities. No rows this period: None from a limit without a box, G = None
        from one with a box (which it gives every period)."""


class LimitSet:
    """The limits of one stage combined: the intersection of their boxes (``lb``, ``ub``, ``unchanged``)
    and their rows stacked in list order (``G``, ``h``; ``has_rows``: some limit gave rows this period).
    With one box (one row limit), ``lb``, ``ub`` (``G``, ``h``) are that limit's own arrays. With several
    row limits, one without rows this period keeps its block as 0 <= 1 while others act (the QP's shape
    is fixed). An empty intersection is left to the QP, which then fails (the step falls back)."""

    def __init__(self, stage: str, limits, n: int, max_rows: int | None = None, box: bool = True):
        self.stage, self.limits = stage, tuple(limits)
        for limit in self.limits:
            if limit.stage != stage:
                raise ValueError(f"{type(limit).__name__} acts on {limit.stage!r}, not on {stage!r}")
            if limit.has_box and not box:
                raise ValueError(f"{stage!r} takes no box ({type(limit).__name__} gives one)")
        self.n_rows = sum(limit.n_rows for limit in self.limits)
        if max_rows is not None and self.n_rows > max_rows:
            raise ValueError(f"{stage!r} takes at most {max_rows} rows, its limits give {self.n_rows}")
        self._one_box = sum(limit.has_box for limit in self.limits) == 1
        self._lb, self._ub = np.full(n, -np.inf), np.full(n, np.inf)  # the intersection of several boxes
        self.lb, self.ub = self._lb, self._ub
        self.unchanged = False
        self.G, self.h = np.zeros((self.n_rows, n)), np.ones(self.n_rows)
        self.has_rows = False
        self._entries = tuple((limit, limit.has_box, limit.n_rows) for limit in self.limits)
        blocks, first = [], 0  # (G, h) views of each row limit's block
        for limit in self.limits:
            if limit.n_rows:
                blocks.append((self.G[first:first + limit.n_rows], self.h[first:first + limit.n_rows]))
                first += limit.n_rows
        self._blocks = blocks if len(blocks) > 1 else None  # None: one row limit (or none), not stacked
        self._rows = [None] * len(blocks)  # this period's Inequalities of the row limits (stacked)
        self._evaluated = False

    def evaluate(self, ctx: LimitContext) -> None:
        """Every limit's inequalities for this period, combined (see the class docstring)."""
        unchanged, has_rows, boxes, k = self._evaluated, False, 0, 0
        one_box, blocks, lb, ub = self._one_box, self._blocks, self._lb, self._ub
        for limit, has_box, n_rows in self._entries:
            ineq = limit.inequalities(ctx)
            if has_box:
                unchanged = unchanged and ineq.unchanged
                if one_box:
                    lb, ub = ineq.lb, ineq.ub
                elif boxes == 0:
                    lb[:] = ineq.lb
                    ub[:] = ineq.ub
                else:
                    np.maximum(lb, ineq.lb, out=lb)
                    np.minimum(ub, ineq.ub, out=ub)
                boxes += 1
            if n_rows:
                acts = ineq is not None and ineq.G is not None
                if blocks is None:
                    if acts:
                        self.G, self.h = ineq.G, ineq.h
                else:
                    self._rows[k] = ineq if acts else None
                    k += 1
                has_rows = has_rows or acts
        self.lb, self.ub, self.unchanged, self.has_rows, self._evaluated = lb, ub, unchanged, has_rows, True
        if has_rows and blocks is not None:
            for (G, h), ineq in zip(blocks, self._rows, strict=True):
                if ineq is None:  # 0 <= 1: the rows stay, met
                    G[:] = 0.0
                    h[:] = 1.0
                else:
                    G[:] = ineq.G
                    h[:] = ineq.h
