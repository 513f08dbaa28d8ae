"""The sweep benchmark's baselines: plain loops in processes of their own, alone or at once."""

from scenarios.bench.sweep import _cells, _Loops


def test_loops_in_their_own_processes_run_the_cells_of_the_loop_in_cell_order():
    here = _cells(500, 0, 3)
    with _Loops(500, 3, 1) as one, _Loops(500, 3, 2) as two:
        alone, first = one.run(), two.run()
        again = two.run()  # a process runs one loop per request
    assert alone["variances"] == first["variances"] == again["variances"] == here["variances"]
    assert len(set(here["variances"])) == 3  # three cells, three seeds
    for timed in (alone, first, again):
        assert timed["wall_s"] > 0 and timed["cpu_s"] > 0
