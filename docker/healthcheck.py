"""The image's HEALTHCHECK: exit 0 when GET /readyz answers 200 (model loaded and warmed up, not draining)."""

import os
import ssl
import sys
import urllib.error
import urllib.request

port = os.environ.get("ADEN_HTTP_PORT", "8000")
# Over HTTPS when the server has a certificate (ADEN_TLS_CERT_FILE); it is our own loopback, so unverified.
tls = bool(os.environ.get("ADEN_TLS_CERT_FILE"))
context = ssl._create_unverified_context() if tls else None
try:
    url = f"{'https' if tls else 'http'}://127.0.0.1:{port}/readyz"
    with urllib.request.urlopen(url, timeout=4, context=context) as answer:
        sys.exit(0 if answer.status == 200 else 1)
except (urllib.error.URLError, OSError) as error:
    print(f"not ready: {error}", file=sys.stderr)
    sys.exit(1)
