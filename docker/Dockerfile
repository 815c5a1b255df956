# pihr server image: the Makefile's install without the dev extras, not editable.
# Build from the repo root:  docker build -f docker/Dockerfile -t pihr .
# or with compose:           docker compose -f docker/compose.yaml up --build
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# The project metadata (pyproject's readme is read at build time), then the folders that pyproject
# maps onto the `pihr` namespace; the shipped scenes (config/) are package data.
COPY pyproject.toml README.md ./
COPY server/ ./server/
COPY clients/ ./clients/
COPY protocol/ ./protocol/
COPY config/ ./config/
COPY bench/ ./bench/
COPY demo/ ./demo/
RUN pip install --no-cache-dir .

# Non-root user; /data holds the SQLite session log (a named volume in compose.yaml takes
# the directory's owner from the image when it is first created).
RUN useradd --system --uid 10001 --user-group --home-dir /app --no-create-home pihr \
    && mkdir -p /data \
    && chown pihr:pihr /data
USER pihr

EXPOSE 8765

HEALTHCHECK --interval=30s --timeout=5s --start-period=15s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8765/health', timeout=4)"]

# Inside the container the server must listen on 0.0.0.0; compose publishes it on the
# host's loopback only.
CMD ["pihr", "serve", "--scene", "chess", "--host", "0.0.0.0", "--port", "8765", "--db", "/data/session.db"]
