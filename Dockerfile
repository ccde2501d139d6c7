# The station image for docker-compose.yml: Python 3.11 with make, the system packages
# scripts/setup-system.sh wants (so its check is a no-op at start), and the venv `make setup` builds,
# so `make run` starts at once.
FROM python:3.11
WORKDIR /srv/station
RUN apt-get update -qq \
 && apt-get install -y -qq --no-install-recommends postgresql \
 && rm -rf /var/lib/apt/lists/*
COPY . .
RUN make setup
EXPOSE 8000 8080
CMD ["make", "run"]
