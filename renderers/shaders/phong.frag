#version 330 core
struct PointLight { vec3 color; float intensity; float range; vec3 position; };
struct DirectionalLight { vec3 color; float intensity; vec3 direction; };
struct SpotLight { vec3 color; float intensity; float range; vec3 position; vec3 direction;
                   float light_angle_scale; float light_angle_offset; };
struct Material {
    vec3 emissive_factor;
#ifdef USE_METALLIC_MATERIAL
    vec4 base_color_factor;
#endif
#ifdef USE_GLOSSY_MATERIAL
    vec4 diffuse_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
#ifdef HAS_DIFFUSE_TEX
    sampler2D diffuse_texture;
#endif
};
uniform Material material;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform vec3 cam_pos;
uniform vec3 ambient_light;
in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef TEXCOORD_0_LOC
in vec2 uv_0;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif
out vec4 frag_color;
const float INV_PI = 0.3183098861837907;
const float SPECULAR = 0.04;
const float SHININESS = 32.0;

vec3 shade(vec3 n, vec3 v, vec3 l, vec3 albedo, vec3 radiance)
{
    float nl = max(dot(n, l), 0.0);
    float nh = max(dot(n, normalize(l + v)), 0.0);
    float spec = SPECULAR * (SHININESS + 8.0) * 0.125 * INV_PI * pow(nh, SHININESS);
    return nl * radiance * (albedo * ((1.0 - SPECULAR) * INV_PI) + spec);
}

void main()
{
#ifdef USE_METALLIC_MATERIAL
    vec4 base_color = material.base_color_factor;
#else
    vec4 base_color = material.diffuse_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    vec4 tex = texture(material.base_color_texture, uv_0);
    base_color *= vec4(tex.rgb * tex.rgb, tex.a);
#endif
#ifdef HAS_DIFFUSE_TEX
    vec4 tex = texture(material.diffuse_texture, uv_0);
    base_color *= vec4(tex.rgb * tex.rgb, tex.a);
#endif
    vec3 v = normalize(cam_pos - frag_position);
#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
#else
    vec3 n = v;
#endif
    vec3 albedo = base_color.rgb;
    vec3 color = albedo * ambient_light;
    for (int i = 0; i < n_point_lights; i++) {
        vec3 d = point_lights[i].position - frag_position;
        float dist2 = dot(d, d);
        color += shade(n, v, d * inversesqrt(dist2), albedo,
                       point_lights[i].color * (point_lights[i].intensity / dist2));
    }
    for (int i = 0; i < n_directional_lights; i++) {
        color += shade(n, v, normalize(-directional_lights[i].direction), albedo,
                       directional_lights[i].color * directional_lights[i].intensity);
    }
    color += material.emissive_factor;
    float alpha = base_color.a;
#ifdef COLOR_0_LOC
    color *= color_multiplier.rgb;
    alpha *= color_multiplier.a;
#endif
    frag_color = clamp(vec4(sqrt(max(color, vec3(0.0))), alpha), 0.0, 1.0);
}
