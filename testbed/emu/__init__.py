"""The emulator's processes: time, the air and the radio nodes.

``timeline`` is the discrete-event core; ``lockstep`` the virtual-time protocol between the
broker and the nodes; ``wallclock`` paces realtime runs; ``broker`` is the air; ``node`` a
radio node process; ``zygote`` forks them; ``kernel`` is the only module touching network
namespaces; ``control`` is the harness's channel to every process; ``eventlog`` their logs.
"""
