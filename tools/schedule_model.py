#!/usr/bin/env python3
"""A discrete-event model of the two threads of a trial step that prepares the next iteration
(`trial_step` in solver/src/solver.rs, iLQR-GNMS(M) with N = L * M stages), fed with span times
read off `gnms bench --repeat MODE --timeline` figures, to compare task layouts without building
each one.

Thread S runs the forward sweep, then the next iteration's Riccati sweep from the last interval,
claiming a task from the back whenever its next interval is not rolled out and either the sweep
needs that task next or the rollouts left would take longer than its sweep (the solver's rule,
with its first guesses). Thread O takes tasks from the back once the forward sweep has passed
them, and from the front while it has not (session 12's front-task rule). A task of one interval
takes `--single` us, a lockstep group of k > 1 intervals `--group` us (`--pair`, `--triple` for
k = 2, 3 if given: the lane instance computes four lanes whatever k is); sweeping an interval takes
`--sweep` us. The model leaves out the pool's wake-up, the locks and the spans' variation.

Prints the end of the sweep for the solver's layout (the singles at the front, groups of four
after them) and the best layouts of the allowed task sizes, tasks listed front to back.

    python3 tools/schedule_model.py --forward 103 --single 77 --group 199 --sweep 38.5
"""
import argparse


def simulate(sizes, forward, single, group, sweep, pair=None, triple=None):
    """End of the sweep (us) for tasks of `sizes` intervals, front to back."""
    m = sum(sizes)
    tasks, i = [], 0
    for k in sizes:
        tasks.append(list(range(i, i + k)))
        i += k
    queue = list(tasks)

    def passed(t):
        return forward * (t[-1] + 1) / m

    def cost(t):
        return {1: single, 2: pair or group, 3: triple or group}.get(len(t), group)

    ready = {}
    t_o, t_s, i = 0.0, forward, m
    rolled, own, swept = 0.0, 0, 0.0
    o_done = False
    while i > 0 or not o_done:
        if not o_done and (t_o <= t_s or i == 0):
            if not queue:
                o_done = True
                continue
            back, front = queue[-1], queue[0]
            if t_o >= forward or passed(back) <= t_o:
                t = queue.pop()
            elif len(queue) > 1 and passed(front) <= t_o:
                t = queue.pop(0)
            else:
                t_o = min(forward, passed(back), passed(front) if len(queue) > 1 else 1e18)
                continue
            t_o = max(t_o, passed(t)) + cost(t)
            for k in t:
                ready[k] = t_o
            continue
        if (i - 1) in ready and ready[i - 1] <= t_s:
            t_s += sweep
            swept += sweep
            i -= 1
            continue
        per_roll = rolled / own if own else 2000.0
        per_sweep = swept / (m - i) if i < m else 1000.0
        needed = bool(queue) and queue[-1][-1] + 1 == i
        left = sum(len(t) for t in queue)
        if queue and (needed or left * per_roll > i * per_sweep):
            t = queue.pop()
            start = max(t_s, passed(t))
            t_s = start + cost(t)
            for k in t:
                ready[k] = t_s
            own += len(t)
            rolled += t_s - start
            continue
        t_s = ready[i - 1] if (i - 1) in ready else max(t_o, t_s + 0.5)
    return t_s


def layouts(n, parts):
    if n == 0:
        yield []
        return
    for k in parts:
        if k <= n:
            for rest in layouts(n - k, parts):
                yield [k] + rest


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--forward", type=float, required=True, help="forward sweep, us")
    ap.add_argument("--single", type=float, required=True, help="rollout of one interval, us")
    ap.add_argument("--group", type=float, required=True, help="lockstep rollout of four, us")
    ap.add_argument("--sweep", type=float, required=True, help="Riccati sweep of one interval, us")
    ap.add_argument("--pair", type=float, help="lockstep rollout of two, us (allows pairs)")
    ap.add_argument("--triple", type=float, help="lockstep rollout of three, us (allows triples)")
    ap.add_argument("--intervals", type=int, default=25)
    ap.add_argument("--best", type=int, default=5)
    a = ap.parse_args()
    times = dict(forward=a.forward, single=a.single, group=a.group, sweep=a.sweep,
                 pair=a.pair, triple=a.triple)
    m = a.intervals
    # `lane_groups` on two threads: count % 4 singles, and one group of four broken into singles.
    groups = max(m // 4 - 1, 0)
    solver = [1] * (m - 4 * groups) + [4] * groups
    parts = [1, 4] + ([2] if a.pair else []) + ([3] if a.triple else [])
    ranked = sorted((simulate(s, **times), s) for s in layouts(m, parts))
    print(f"the solver's layout {''.join(map(str, solver))}: {simulate(solver, **times):.0f} us")
    print(f"best of {len(ranked)} layouts of tasks of {parts} intervals (front to back):")
    for end, s in ranked[: a.best]:
        print(f"  {end:6.0f} us  {''.join(map(str, s))}")


if __name__ == "__main__":
    main()
