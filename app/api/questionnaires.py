"""The A3.6 questionnaire: one set of answers per subject and interface.

Why apart: answers are checked against the definition's questionnaire (app.study.validate_answers)
inside app.db.records.submit_questionnaire, so a bad answer is a 422 before anything is written.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import DefinitionDep, RecordErrorRoute, SessionDep, WhoDep
from app.api.schemas import QuestionnaireIn, QuestionnaireOut
from app.auth.deps import Authorized
from app.db import records
from app.db.models import QuestionnaireAnswer, Subject
from app.db.records import get_or_404

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/api", route_class=RecordErrorRoute, dependencies=[Authorized])


@router.post("/subjects/{subject_id}/questionnaires", status_code=201, response_model=QuestionnaireOut,
             tags=["questionnaire"], summary="Submit the A3.6 questionnaire about one interface")
def submit_questionnaire(subject_id: int, body: QuestionnaireIn, db: SessionDep, definition: DefinitionDep,
                         who: WhoDep) -> QuestionnaireAnswer:
    return records.submit_questionnaire(db, definition=definition, subject_id=subject_id,
                                        interface=body.interface, answers=body.answers, who=who)


@router.get("/subjects/{subject_id}/questionnaires", response_model=list[QuestionnaireOut],
            tags=["questionnaire"], summary="The subject's questionnaire answers")
def list_questionnaires(subject_id: int, db: SessionDep) -> Sequence[QuestionnaireAnswer]:
    get_or_404(db, Subject, subject_id)
    return db.scalars(select(QuestionnaireAnswer).where(QuestionnaireAnswer.subject_id == subject_id)
                      .order_by(QuestionnaireAnswer.id)).all()
