openapi: 3.0.3
info:
  title: Piazza hub protocol
  version: "1"
  description: >
    Phones log in, register their device, join a job, start a session and upload the frames
    they select; the hub persists each frame before it answers and grows one model per job.
    See docs/protocol.md for the flow and the rules.
servers:
  - url: http://{hub}:{port}
    variables:
      hub: {default: 127.0.0.1}
      port: {default: "8080"}
security:
  - bearer: []
components:
  securitySchemes:
    bearer: {type: http, scheme: bearer}
  schemas:
    SurveyInfo:
      type: object
      properties:
        present: {type: boolean}
        name: {type: string}
        points: {type: integer}
        fields: {type: array, items: {type: string}}
        uploaded: {type: number}
    InspectionStatus:
      type: object
      properties:
        running: {type: boolean}
        has_result: {type: boolean}
        survey: {type: string, nullable: true}
        stage: {type: string}
        done: {type: integer}
        total: {type: integer}
        error: {type: string}
        result: {type: object, description: "version, source, survey, alignment, parameters, summary, seconds (docs/protocol.md)"}
    DenseStatus:
      type: object
      properties:
        running: {type: boolean}
        has_cloud: {type: boolean}
        version: {type: integer, description: Model version of the finished cloud}
        points: {type: integer}
        running_version: {type: integer}
        stage: {type: string}
        done: {type: integer}
        total: {type: integer}
        error: {type: string}
        live: {type: boolean, description: Live densification is on for the job}
    JoinLink:
      type: object
      properties:
        id: {type: integer}
        job: {type: integer}
        kind: {type: string, enum: [capture, view]}
        created: {type: number}
        expires: {type: number}
        revoked: {type: boolean}
        code: {type: string, description: Only when just made}
        path: {type: string, description: "Only when just made: /capture?job=ID#code=CODE or /jobs/ID#code=CODE"}
        link: {type: string, description: "path after --public-url, when the hub has one"}
    ModelVersion:
      type: object
      properties:
        version: {type: integer}
        saved: {type: number}
        cameras: {type: integer}
        points: {type: integer}
        models: {type: integer}
        frames: {type: integer}
    Error:
      type: object
      required: [error]
      properties: {error: {type: string}}
    Job:
      type: object
      properties:
        id: {type: integer}
        name: {type: string}
        owner: {type: integer}
        role: {type: string, enum: [owner, contributor]}
        created: {type: number}
    Frame:
      type: object
      properties:
        id: {type: integer}
        frame_id: {type: string}
        device: {type: integer}
        session: {type: integer}
        capture_time: {type: number}
        state: {type: string, enum: [pending, registered, failed]}
        reason: {type: string}
        sha256: {type: string}
        duplicate: {type: boolean}
    FrameMetadata:
      type: object
      required: [frame_id, session]
      properties:
        frame_id: {type: string, pattern: "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$"}
        session: {type: integer}
        capture_time: {type: number}
        focal_px: {type: number, exclusiveMinimum: true, minimum: 0}
        gravity: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
        accelerometer:
          type: array
          maxItems: 10000
          items: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
    Camera:
      type: object
      properties:
        id: {type: integer}
        model: {type: string}
        width: {type: integer}
        height: {type: integer}
        params: {type: array, items: {type: number}}
    Model:
      type: object
      properties:
        version: {type: integer}
        changed: {type: boolean}
        delta: {type: boolean, description: "true: only what changed since `since`"}
        since: {type: integer}
        removed_cameras: {type: array, items: {type: integer}}
        removed_points: {type: array, items: {type: integer}}
        models: {type: integer}
        frames: {type: integer}
        devices: {type: object, additionalProperties: {type: object}}
        cameras:
          type: array
          items:
            type: object
            properties:
              image: {type: integer}
              name: {type: string}
              device: {type: integer}
              session: {type: integer}
              qvec: {type: array, items: {type: number}}
              tvec: {type: array, items: {type: number}}
              camera: {$ref: "#/components/schemas/Camera"}
        num_points: {type: integer}
        points:
          type: object
          properties:
            id: {type: array, items: {type: integer}}
            xyz: {type: array, items: {type: number}}
            rgb: {type: array, items: {type: integer}}
            devices: {type: array, items: {type: integer}}
  responses:
    BadRequest: {description: Malformed input, content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
    Unauthorized: {description: No valid token, content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
    Forbidden: {description: Not the user's job, content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
    NotFound: {description: No such resource, content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
paths:
  /api/v1/health:
    get:
      security: []
      responses: {"200": {description: The hub is up}}
  /api/v1/users:
    post:
      security: []
      summary: Create an account (only with --open-registration)
      requestBody:
        content:
          application/json:
            schema:
              type: object
              required: [name, password]
              properties: {name: {type: string}, password: {type: string, minLength: 8}, email: {type: string}}
      responses:
        "201": {description: Created}
        "400": {$ref: "#/components/responses/BadRequest"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "409": {description: Name taken}
  /api/v1/login:
    post:
      security: []
      requestBody:
        content:
          application/json:
            schema:
              type: object
              required: [name, password]
              properties: {name: {type: string}, password: {type: string}}
      responses:
        "200":
          description: A token
          content:
            application/json:
              schema: {type: object, properties: {token: {type: string}, user: {type: object}}}
        "401": {$ref: "#/components/responses/Unauthorized"}
  /api/v1/logout:
    post:
      responses: {"200": {description: Token revoked}, "401": {$ref: "#/components/responses/Unauthorized"}}
  /api/v1/devices:
    post:
      requestBody:
        content:
          application/json:
            schema:
              type: object
              properties: {manufacturer: {type: string}, model: {type: string}, os: {type: string}}
      responses:
        "201":
          description: The device (the same id for the same account and hardware)
          content:
            application/json:
              schema: {type: object, properties: {id: {type: integer}, stable_key: {type: string}}}
        "400": {$ref: "#/components/responses/BadRequest"}
  /api/v1/jobs:
    get:
      parameters:
        - {name: name, in: query, schema: {type: string}}
      responses:
        "200":
          description: Jobs the user owns or contributes to
          content:
            application/json:
              schema: {type: object, properties: {jobs: {type: array, items: {$ref: "#/components/schemas/Job"}}}}
    post:
      requestBody:
        content:
          application/json:
            schema: {type: object, required: [name], properties: {name: {type: string}}}
      responses:
        "201": {description: Created, content: {application/json: {schema: {$ref: "#/components/schemas/Job"}}}}
        "409": {description: Name taken}
  /api/v1/jobs/{job}:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      responses:
        "200": {description: The job with frame counts, queue and model version}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {$ref: "#/components/responses/NotFound"}
  /api/v1/jobs/{job}/sessions:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    post:
      requestBody:
        content:
          application/json:
            schema: {type: object, required: [device], properties: {device: {type: integer}}}
      responses:
        "201": {description: The session id}
        "400": {$ref: "#/components/responses/BadRequest"}
        "403": {$ref: "#/components/responses/Forbidden"}
  /api/v1/jobs/{job}/sessions/{session}/end:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: session, in: path, required: true, schema: {type: integer}}
    post:
      responses: {"200": {description: Ended}, "404": {$ref: "#/components/responses/NotFound"}}
  /api/v1/jobs/{job}/frames:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      responses:
        "200":
          description: Every frame with its state
          content:
            application/json:
              schema: {type: object, properties: {frames: {type: array, items: {$ref: "#/components/schemas/Frame"}}}}
    post:
      summary: Upload a frame; stored (fsynced) before the answer
      requestBody:
        content:
          multipart/form-data:
            schema:
              type: object
              required: [metadata, image]
              properties:
                metadata: {$ref: "#/components/schemas/FrameMetadata"}
                image: {type: string, format: binary}
      responses:
        "201": {description: Stored, content: {application/json: {schema: {$ref: "#/components/schemas/Frame"}}}}
        "200": {description: Stored before (same frame id and bytes), content: {application/json: {schema: {$ref: "#/components/schemas/Frame"}}}}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "409": {description: Frame id used for other bytes}
        "413": {description: Over the size limit}
        "422": {description: Not a JPEG or PNG image}
  /api/v1/jobs/{job}/model:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: since, in: query, schema: {type: integer}}
      - {name: max_points, in: query, schema: {type: integer}}
    get:
      responses:
        "200": {description: "The model, what changed since `since`, or changed false", content: {application/json: {schema: {$ref: "#/components/schemas/Model"}}}}
  /api/v1/jobs/{job}/cameras:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      responses:
        "200":
          description: Intrinsics of the calibration groups
          content:
            application/json:
              schema: {type: object, properties: {cameras: {type: array, items: {$ref: "#/components/schemas/Camera"}}}}
  /api/v1/jobs/{job}/export:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: format, in: query, required: true, schema: {type: string, enum: [colmap-txt, colmap-bin, ply, dense-ply]}}
    get:
      responses:
        "200":
          description: A tar of sparse/ (COLMAP) or a binary PLY
          content:
            application/x-tar: {schema: {type: string, format: binary}}
            application/octet-stream: {schema: {type: string, format: binary}}
        "400": {$ref: "#/components/responses/BadRequest"}
  /api/v1/jobs/{job}/dense:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    post:
      summary: Start densifying the job's current model in the background
      description: >-
        Maps of views that have not moved since an earlier run are reused. With
        `piazza serve --live-dense` densification runs by itself as frames arrive; this then
        asks the background loop for a round (202).
      responses:
        "202": {description: Started, content: {application/json: {schema: {$ref: "#/components/schemas/DenseStatus"}}}}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {description: The job has no model yet}
        "409": {description: A run is going on}
        "422": {description: Fewer than two registered frames}
    delete:
      summary: Cancel the densification going on (maps already finished stay for the next run)
      responses:
        "202": {description: Cancelled or nothing running, content: {application/json: {schema: {$ref: "#/components/schemas/DenseStatus"}}}}
        "403": {$ref: "#/components/responses/Forbidden"}
    get:
      summary: The latest finished dense cloud
      responses:
        "200":
          description: Binary PLY (double xyz, normals, RGB, scalar_num_views, scalar_num_devices, scalar_confidence)
          headers:
            X-Piazza-Model-Version: {schema: {type: integer}}
          content:
            application/octet-stream: {schema: {type: string, format: binary}}
        "404": {description: No dense cloud yet}
  /api/v1/jobs/{job}/dense/status:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      responses:
        "200": {description: The densification status, content: {application/json: {schema: {$ref: "#/components/schemas/DenseStatus"}}}}
  /api/v1/jobs/{job}/survey:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    post:
      summary: Store the job's reference survey (the body is the file; read whole before it is kept)
      parameters:
        - {name: name, in: query, required: true, schema: {type: string}, description: "File name with its extension: .las, .ply, .xyz, .txt, .csv, .asc, .pts"}
      requestBody:
        content:
          application/octet-stream: {schema: {type: string, format: binary}}
      responses:
        "201": {description: Stored, content: {application/json: {schema: {$ref: "#/components/schemas/SurveyInfo"}}}}
        "400": {$ref: "#/components/responses/BadRequest"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "409": {description: An inspection is running}
        "413": {description: Larger than the hub's body limit}
        "422": {description: A file Piazza cannot read (LAZ, E57, damaged, NaN coordinates, empty); the message says why}
    get:
      responses:
        "200": {description: The stored survey, content: {application/json: {schema: {$ref: "#/components/schemas/SurveyInfo"}}}}
  /api/v1/jobs/{job}/inspection:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    post:
      summary: Align the job's cloud to the survey (with scale) and compute M3C2 distances in the background
      requestBody:
        content:
          application/json:
            schema:
              type: object
              properties:
                source: {type: string, enum: [dense, sparse]}
                pairs: {type: array, items: {type: array, items: {type: number}, minItems: 6, maxItems: 6}, description: "At least 3: x y z of the job's cloud, then X Y Z of the survey"}
                overlap: {type: number}
                normal_radius: {type: number}
                cylinder_radius: {type: number}
                cylinder_half_length: {type: number}
                core_spacing: {type: number}
                registration_error: {type: number}
                median: {type: boolean}
                max_core_points: {type: integer}
      responses:
        "202": {description: Started, content: {application/json: {schema: {$ref: "#/components/schemas/InspectionStatus"}}}}
        "400": {$ref: "#/components/responses/BadRequest"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {description: No survey, or no such cloud yet}
        "409": {description: A run is going on}
    delete:
      summary: Cancel the inspection going on
      responses:
        "202": {description: Cancelled or nothing running, content: {application/json: {schema: {$ref: "#/components/schemas/InspectionStatus"}}}}
    get:
      summary: The last deviation map, binary PLY in the survey's coordinates with CloudCompare's M3C2 fields
      responses:
        "200": {description: Binary PLY, content: {application/octet-stream: {schema: {type: string, format: binary}}}}
        "404": {description: No deviation map yet}
  /api/v1/jobs/{job}/inspection/status:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      responses:
        "200": {description: The inspection status and the last result, content: {application/json: {schema: {$ref: "#/components/schemas/InspectionStatus"}}}}
  /api/v1/jobs/{job}/inspection/map:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      summary: The last deviation map in the model's frame, for viewers
      responses:
        "200":
          description: Points (flat x y z list), distance, uncertainty (null where none), significant (0/1), result
          content: {application/json: {schema: {type: object}}}
        "404": {description: No deviation map yet}
  /api/v1/jobs/{job}/invitations:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    post:
      requestBody:
        content:
          application/json:
            schema: {type: object, required: [email], properties: {email: {type: string}}}
      responses:
        "201":
          description: The link to pass on, its code and the invitation's id
          content:
            application/json:
              schema: {type: object, properties: {id: {type: integer}, link: {type: string}, code: {type: string}, mailed: {type: boolean}}}
        "403": {$ref: "#/components/responses/Forbidden"}
    get:
      summary: The job's invitations (owner only; no codes)
      responses:
        "200": {description: "id, email, created, expires, revoked, accepted_by and accepted once accepted", content: {application/json: {schema: {type: object, properties: {invitations: {type: array, items: {type: object}}}}}}}
        "403": {$ref: "#/components/responses/Forbidden"}
  /api/v1/jobs/{job}/invitations/{invitation}:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: invitation, in: path, required: true, schema: {type: integer}}
    delete:
      summary: Revoke an open invitation (owner only); its code answers 404 from then on
      responses:
        "200": {description: Revoked}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {$ref: "#/components/responses/NotFound"}
        "409": {description: Accepted already; remove the contributor instead}
  /api/v1/jobs/{job}/contributors:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      summary: The job's contributors
      responses:
        "200": {description: Users, content: {application/json: {schema: {type: object, properties: {contributors: {type: array, items: {type: object, properties: {id: {type: integer}, name: {type: string}}}}}}}}}
  /api/v1/jobs/{job}/contributors/{user}:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: user, in: path, required: true, schema: {type: integer}}
    delete:
      summary: Remove a contributor (the owner), or leave (the contributor); their frames stay
      responses:
        "200": {description: Removed}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {$ref: "#/components/responses/NotFound"}
  /api/v1/jobs/{job}/links:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    post:
      summary: A join link into the job (owner or contributor with an account)
      requestBody:
        content:
          application/json:
            schema: {type: object, properties: {kind: {type: string, enum: [capture, view]}, expires_hours: {type: number}}}
      responses:
        "201": {description: The link with its code, content: {application/json: {schema: {$ref: "#/components/schemas/JoinLink"}}}}
        "403": {$ref: "#/components/responses/Forbidden"}
    get:
      responses:
        "200": {description: The job's links (no codes), content: {application/json: {schema: {type: object, properties: {links: {type: array, items: {$ref: "#/components/schemas/JoinLink"}}}}}}}
  /api/v1/jobs/{job}/links/{link}:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: link, in: path, required: true, schema: {type: integer}}
    delete:
      summary: Revoke a link; its code and tokens answer 401 from then on
      responses:
        "200": {description: Revoked}
        "404": {$ref: "#/components/responses/NotFound"}
  /api/v1/join:
    post:
      security: []
      summary: Trade a join link's code for a token scoped to its job
      requestBody:
        content:
          application/json:
            schema: {type: object, required: [code], properties: {code: {type: string}}}
      responses:
        "200":
          description: The token, the link's kind and job
          content:
            application/json:
              schema:
                type: object
                properties:
                  token: {type: string}
                  kind: {type: string, enum: [capture, view]}
                  expires: {type: number}
                  job: {$ref: "#/components/schemas/Job"}
        "401": {$ref: "#/components/responses/Unauthorized"}
  /api/v1/me:
    get:
      responses:
        "200": {description: "The user; for a link's token also job and kind", content: {application/json: {schema: {type: object, properties: {id: {type: integer}, name: {type: string}, job: {type: integer}, kind: {type: string}}}}}}
        "401": {$ref: "#/components/responses/Unauthorized"}
  /api/v1/capture/settings:
    get:
      security: []
      responses:
        "200": {description: "The frame selector's thresholds (selector) and the capture page's settings", content: {application/json: {schema: {type: object}}}}
  /api/v1/jobs/{job}/versions:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      responses:
        "200": {description: The kept model versions, oldest first, content: {application/json: {schema: {type: object, properties: {versions: {type: array, items: {$ref: "#/components/schemas/ModelVersion"}}}}}}}
  /api/v1/jobs/{job}/versions/{version}:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: version, in: path, required: true, schema: {type: integer}}
      - {name: max_points, in: query, schema: {type: integer}}
    get:
      responses:
        "200": {description: "That version's model, whole, as /model answers", content: {application/json: {schema: {type: object}}}}
        "404": {$ref: "#/components/responses/NotFound"}
  /api/v1/jobs/{job}/versions/{version}/ply:
    parameters:
      - {name: job, in: path, required: true, schema: {type: integer}}
      - {name: version, in: path, required: true, schema: {type: integer}}
    get:
      responses:
        "200": {description: The version's sparse cloud, binary PLY, content: {application/octet-stream: {}}}
        "404": {$ref: "#/components/responses/NotFound"}
  /api/v1/invitations/{code}/accept:
    parameters: [{name: code, in: path, required: true, schema: {type: string}}]
    post:
      responses:
        "200": {description: The job, now shared, content: {application/json: {schema: {$ref: "#/components/schemas/Job"}}}}
        "404": {$ref: "#/components/responses/NotFound"}
        "409": {description: Accepted by another user}
  /api/v1/jobs/{job}/events:
    parameters: [{name: job, in: path, required: true, schema: {type: integer}}]
    get:
      summary: WebSocket of the job's events (device_joined, frame_received, frames_registered, model_updated, dense_progress, dense_finished, dense_failed; see docs/protocol.md)
      responses:
        "101": {description: Switching protocols}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
