# The station image for docker-compose.yml: Python 3.11 with make and the venv `make setup-run` builds,
# so `make run` starts at once. Running needs no database server in the image: the records go to the
# compose file's `db` service.
FROM python:3.11
WORKDIR /srv/station
COPY . .
RUN make setup-run
EXPOSE 8000 8080
CMD ["make", "run"]
