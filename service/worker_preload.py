"""The forkserver's preload of the CPU slots: importing it loads and warms up what jobs use.

Listed in ``service.worker_pool.PRELOAD``; the forkserver imports it once, before it forks any
CPU slot (:func:`service.worker_child.prepare`: USD, MaterialX, one small conversion). Nothing
else imports it.
"""

from __future__ import annotations

from service.worker_child import prepare

prepare()
