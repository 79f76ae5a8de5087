#!/usr/bin/env python3
# Slow connections (slowloris) against a running hub: opens N connections from 127.0.0.1 that
# each send half a request header and stall, counts those answered 503 at once, asks
# /api/v1/health from another address (127.0.0.2) three times, and after 11 s counts the slow
# connections the hub still holds open. Usage: slowloris.py PORT N (raise ulimit -n above N).
import socket, sys, time
port = int(sys.argv[1]); n = int(sys.argv[2])
conns = []; refused = 0; errors = 0
t0 = time.time()
for i in range(n):
    try:
        s = socket.socket(); s.settimeout(2)
        s.connect(("127.0.0.1", port))
        s.send(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n")
        conns.append(s)
    except Exception as e:
        errors += 1
print(f"opened {len(conns)} slow connections in {time.time()-t0:.1f} s, {errors} connect errors")
time.sleep(0.5)
for s in conns:
    s.setblocking(False)
    try:
        d = s.recv(100)
        if d.startswith(b"HTTP/1.1 503"): refused += 1
    except BlockingIOError: pass
    except Exception: pass
print(f"{refused} answered 503 at once")
for attempt in range(3):
    t = time.time()
    o = socket.socket(); o.bind(("127.0.0.2", 0)); o.settimeout(5); o.connect(("127.0.0.1", port))
    o.send(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
    ans = o.recv(200); o.close()
    line = ans.split(b"\r\n")[0].decode()
    print(f"another address: {line} in {1000*(time.time()-t):.1f} ms")
time.sleep(11)
alive = 0
for s in conns:
    try:
        s.setblocking(True); s.settimeout(0.05)
        d = s.recv(100)
        if d == b"": continue
    except socket.timeout: alive += 1
    except Exception: pass
print(f"after 11 s (header timeout 10 s): {alive} of the slow connections still open")
