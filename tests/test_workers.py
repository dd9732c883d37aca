"""Forked worker pools: a worker forked while the parent draws a progress
bar starts, and a pool's worker runs its own jobs in itself."""

import multiprocessing

from egograph import workers


def _open_a_progress_bar() -> None:
    workers._start_worker()  # the pool's initializer
    from tqdm import tqdm

    tqdm(disable=True)  # takes tqdm's class lock, as every solver's bar does


def test_a_worker_forked_while_the_progress_bar_holds_its_lock_does_not_hang():
    """Without the initializer the child's copy of tqdm's thread lock stays
    held for ever (checked by hand: the child then hangs)."""
    import threading
    import time

    from tqdm import tqdm

    tqdm(disable=True)
    held = threading.Event()

    def draw():  # the runner's progress bar, in another thread than the pool's forks
        with tqdm.get_lock():
            held.set()
            time.sleep(0.3)

    thread = threading.Thread(target=draw)
    thread.start()
    held.wait()
    worker = multiprocessing.get_context("fork").Process(target=_open_a_progress_bar)
    worker.start()
    thread.join()
    worker.join(5.0)
    hung = worker.is_alive()
    if hung:
        worker.kill()
        worker.join()
    assert not hung and worker.exitcode == 0


def _inside_a_worker(_) -> bool:
    return workers.can_fork_workers()


def test_a_pools_worker_knows_it_cannot_fork_workers_of_its_own():
    assert workers.can_fork_workers()
    with workers.fork_pool(1) as pool:
        assert pool.map(_inside_a_worker, [0]) == [False]


def _sigterm_action(_) -> object:
    import signal

    return signal.getsignal(signal.SIGTERM)


def test_a_pools_worker_dies_quietly_on_sigterm_whatever_its_parent_handles():
    """The command line raises on SIGTERM; its workers, which the pool ends
    with SIGTERM, take the default action instead of printing tracebacks."""
    import signal

    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        with workers.fork_pool(1) as pool:
            assert pool.map(_sigterm_action, [0]) == [signal.SIG_DFL]
    finally:
        signal.signal(signal.SIGTERM, previous)
