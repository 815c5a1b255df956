using System;
using System.Globalization;
using System.IO;
using Newtonsoft.Json;
using Newtonsoft.Json.Linq;

namespace Pihr
{
    /// <summary>A frame that is not a valid message of this protocol version.</summary>
    public sealed class ProtocolException : Exception
    {
        public ProtocolException(string message) : base(message) { }
    }

    /// <summary>
    /// The little JSON this client needs, on the API that Newtonsoft.Json 6 (Debian) and 13 (Unity's
    /// com.unity.nuget.newtonsoft-json) share: JObject, JToken, JsonTextReader, JsonConvert.
    /// </summary>
    public static class Json
    {
        /// <summary>One frame's object. Strings stay strings (no date guessing); numbers with a
        /// fraction or exponent are doubles.</summary>
        public static JObject ParseObject(string text)
        {
            using (var reader = new JsonTextReader(new StringReader(text)))
            {
                reader.DateParseHandling = DateParseHandling.None;
                reader.FloatParseHandling = FloatParseHandling.Double;
                JToken token;
                try
                {
                    token = JToken.ReadFrom(reader);
                }
                catch (JsonException e)
                {
                    throw new ProtocolException("not JSON: " + e.Message);
                }
                JObject obj = token as JObject;
                if (obj == null)
                    throw new ProtocolException("a frame must hold one JSON object");
                return obj;
            }
        }

        /// <summary>Compact JSON text; doubles are written so that they read back exactly.</summary>
        public static string Write(JObject obj)
        {
            return obj.ToString(Formatting.None);
        }

        public static double Number(JToken token, string field)
        {
            if (token == null || (token.Type != JTokenType.Float && token.Type != JTokenType.Integer))
                throw new ProtocolException(field + ": expected a number");
            return token.Type == JTokenType.Integer
                ? Convert.ToDouble(((JValue)token).Value, CultureInfo.InvariantCulture)
                : (double)token;
        }

        public static long Integer(JToken token, string field)
        {
            if (token == null || token.Type != JTokenType.Integer)
                throw new ProtocolException(field + ": expected an integer");
            return Convert.ToInt64(((JValue)token).Value, CultureInfo.InvariantCulture);
        }

        public static JToken Field(JObject obj, string name, bool required)
        {
            JToken token;
            if (!obj.TryGetValue(name, out token) || token.Type == JTokenType.Null)
            {
                if (required)
                    throw new ProtocolException(name + ": missing");
                return null;
            }
            return token;
        }

        public static string String(JObject obj, string name, bool required = true)
        {
            JToken token = Field(obj, name, required);
            if (token == null)
                return null;
            if (token.Type != JTokenType.String)
                throw new ProtocolException(name + ": expected a string");
            return (string)token;
        }

        public static bool Bool(JObject obj, string name)
        {
            JToken token = Field(obj, name, true);
            if (token.Type != JTokenType.Boolean)
                throw new ProtocolException(name + ": expected true or false");
            return (bool)token;
        }

        public static Vec3 Point(JObject obj, string name)
        {
            return Vec3.FromToken(Field(obj, name, true), name);
        }

        /// <summary>A point that may be absent (or null): null then.</summary>
        public static Vec3? OptionalPoint(JObject obj, string name)
        {
            JToken token = Field(obj, name, false);
            return token == null ? (Vec3?)null : Vec3.FromToken(token, name);
        }

        public static JObject Object(JObject obj, string name, bool required = true)
        {
            JToken token = Field(obj, name, required);
            if (token == null)
                return null;
            JObject o = token as JObject;
            if (o == null)
                throw new ProtocolException(name + ": expected an object");
            return o;
        }
    }
}
