#!/usr/bin/env python3
"""Plays the frames `upperface serve` streams, in order, at their own times (standard library only).
Usage: serve_client.py URL "TEXT"              (POST /v1/say)
       serve_client.py URL speech.wav words.TextGrid   (POST /v1/predict)"""
import base64, json, sys, time, urllib.request, uuid

url, args = sys.argv[1].rstrip("/"), sys.argv[2:]
if len(args) == 1:
    req = urllib.request.Request(url + "/v1/say", json.dumps({"text": args[0]}).encode(),
                                 {"Content-Type": "application/json"})
else:
    b = uuid.uuid4().hex
    body = b"".join(b"--%s\r\nContent-Disposition: form-data; name=\"%s\"; filename=\"f\"\r\n\r\n%s\r\n"
                    % (b.encode(), name, open(path, "rb").read())
                    for name, path in ((b"audio", args[0]), (b"words", args[1]))) + b"--%s--\r\n" % b.encode()
    req = urllib.request.Request(url + "/v1/predict", body,
                                 {"Content-Type": "multipart/form-data; boundary=" + b})
req.add_header("Accept", "application/x-ndjson")
t0, fps, columns = None, 24.0, []
with urllib.request.urlopen(req) as stream:
    for line in stream:                                # one JSON object per line, as it arrives
        msg = json.loads(line)
        if msg["type"] == "speech":                    # /v1/say: the audio to play alongside
            open("speech.wav", "wb").write(base64.b64decode(msg["speech"]["wav_base64"]))
        elif msg["type"] == "start":
            fps, columns = msg["fps"], msg["columns"]
        elif msg["type"] == "frames":
            t0 = t0 or time.monotonic()                # the clock starts with the first frame
            for i, row in enumerate(msg["values"]):
                k = msg["first"] + i
                time.sleep(max(0.0, t0 + k / fps - time.monotonic()))   # frame k is due at k / fps
                print(f"{k / fps:7.3f} s  " + " ".join(f"{c}={v:+.3f}" for c, v in zip(columns, row)))
        elif msg["type"] == "error":
            sys.exit("server: " + msg["error"]["message"])
