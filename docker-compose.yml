# autorl on one machine with Docker: PostgreSQL, the study service, and workers that scale.
#
#   export AUTORL_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
#   docker compose up -d --build --scale worker=8
#   autorl run examples/quick.toml --server http://127.0.0.1:8765 --detach
#   autorl report hopper-ppo-quick --server http://127.0.0.1:8765
#
# Workers on other machines join with `autorl-worker --server http://THIS_HOST:8765` and the
# same AUTORL_TOKEN. `docker compose stop worker` sends SIGTERM: each worker gives its trial
# back to the queue before it exits (stop_grace_period leaves it the time).
name: autorl

x-autorl-env: &autorl-env
  AUTORL_TOKEN: ${AUTORL_TOKEN:?set AUTORL_TOKEN to a secret of at least 16 characters}

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: autorl
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-autorl}
      POSTGRES_DB: autorl
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U autorl -d autorl"]
      interval: 2s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  server:
    build: .
    image: autorl:latest
    # Migrations first (a no-op when the schema is current), then the service.
    command: ["sh", "-c", "autorl db upgrade && exec autorl server --log-level info"]
    environment:
      <<: *autorl-env
      AUTORL_DATABASE_URL: postgresql+psycopg://autorl:${POSTGRES_PASSWORD:-autorl}@postgres:5432/autorl
      AUTORL_HOST: 0.0.0.0
      AUTORL_PORT: "8765"
      AUTORL_LEASE_SECONDS: "300"
    ports:
      - "${AUTORL_PUBLISH:-127.0.0.1:8765}:8765"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8765/healthz')"]
      interval: 5s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  worker:
    build: .
    image: autorl:latest  # the same image as the server's (built once, from the cache)
    command: ["autorl-worker", "--poll-max", "10"]
    environment:
      <<: *autorl-env
      AUTORL_SERVER: http://server:8765
      MUJOCO_GL: egl
    depends_on:
      server:
        condition: service_healthy
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  pgdata:
