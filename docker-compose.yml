# The station and its PostgreSQL database. `docker compose up` builds the station image (Dockerfile)
# and runs the same command as `make run`, with the records in PostgreSQL instead of the SQLite file.
# The station's API and its docs are then at http://localhost:8000 (/docs) and the 3D view at http://localhost:8080.
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: station
      POSTGRES_PASSWORD: station
      POSTGRES_DB: station
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U station -d station"]
      interval: 2s
      timeout: 5s
      retries: 30
    restart: unless-stopped

  station:
    build: .
    command: make run
    environment:
      STATION_DATABASE_URL: postgresql+psycopg://station:station@db:5432/station
      STATION_HOST: 0.0.0.0
      STATION_DATA_DIR: /srv/station/data
    ports:
      - "8000:8000"
      - "8080:8080"
    volumes:
      - station-data:/srv/station/data
    depends_on:
      db:
        condition: service_healthy
    restart: unless-stopped

volumes:
  db-data:
  station-data:
