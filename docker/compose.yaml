# docker compose -f docker/compose.yaml up --build -d
# The user tokens are printed at start:  docker compose -f docker/compose.yaml logs pihr
services:
  pihr:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: pihr:latest
    # The Dockerfile's CMD runs `pihr serve` on the chess scene; to serve another scene, add e.g.
    # command: ["pihr", "serve", "--scene", "config/scenes/two-user-seed0.toml", "--host", "0.0.0.0", "--port", "8765", "--db", "/data/session.db"]
    ports:
      - "127.0.0.1:8765:8765"
    volumes:
      - pihr-data:/data
    restart: unless-stopped

volumes:
  pihr-data:
