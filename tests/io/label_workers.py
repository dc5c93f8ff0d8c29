"""Worker processes of the label store tests (a module of its own: a spawned child imports only this)."""

from __future__ import annotations

from cellkit.io.people.label_store import LabelStore


def labeller(databases, name, frames, barrier, queue) -> None:
    """In each (url, session) in turn: take frames as the store hands them out and label each until none
    is left; report (url, name, frames)."""
    for url, session in databases:
        with LabelStore(url, session, block=4) as store:
            barrier.wait()
            frame, done = store.claim(name, frames), []
            while frame is not None:
                done.append(frame)
                frame = store.record_label(name, frame, "1", frames=frames).next_frame
        queue.put((url, name, done))
