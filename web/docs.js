// The API docs (Swagger UI, vendored): every request it makes, the schema's and "Try it out"'s,
// carries the token this page was opened with (a header: the rig keeps tokens out of cookies).
"use strict";
(() => {
  const token = new URLSearchParams(location.search).get("token");
  const place = document.getElementById("swagger-ui");
  window.ui = SwaggerUIBundle({
    url: place.dataset.openapi, dom_id: "#swagger-ui", layout: "BaseLayout", deepLinking: true,
    showExtensions: true, showCommonExtensions: true,
    presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset],
    requestInterceptor: (request) => {
      if (token && !request.headers.Authorization) request.headers.Authorization = `Bearer ${token}`;
      return request;
    },
  });
})();
