"""The memory figures of health: RSS from /proc, the C allocator's bytes in use, Python's blocks."""

from __future__ import annotations

import os

from services.common.memory import malloc_in_use_bytes, memory_levels, rss_bytes


def test_rss_of_this_process_and_of_none():
    assert rss_bytes() > 10 * 2**20
    assert rss_bytes(os.getpid()) > 10 * 2**20
    assert rss_bytes(2**22 + 12345) == 0  # no such process


def test_malloc_in_use_follows_an_allocation_and_its_release():
    before = malloc_in_use_bytes()
    block = bytearray(32 * 2**20)  # PyMem_RawMalloc: the C allocator
    held = malloc_in_use_bytes()
    del block
    after = malloc_in_use_bytes()
    assert held - before >= 31 * 2**20
    assert held - after >= 31 * 2**20


def test_levels_are_named_and_positive():
    levels = memory_levels()
    assert set(levels) == {"memory/rss_mb", "memory/malloc_mb", "memory/py_blocks"}
    assert all(value > 0 for value in levels.values())
